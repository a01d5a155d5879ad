"""Issue 12, item 2 (an experiment, not used by the proposal): does the CT itself show the neck?

    PYTHONPATH=. .venv/bin/python benchmarks/bench_ostium_ct.py [--out benchmarks/results]

Along the appendage's centreline (the surface proposal's branch, ``branch_profile``), the CT is
resliced normal to the centreline (``laa_core.surface.reslice.sample_plane``, 0.5 mm pixels, a
60 mm window); the contrast lumen is the connected region around the centreline point brighter
than halfway between the appendage's own blood pool (median HU at the centreline points of
its distal third) and myocardium (100 HU). Its area and solidity per mm form a profile that
goes through the same neck rules as the surface's (``find_ostium``). Cases: the real CT
(through the CNN, as ``bench_ostium.ct_atrium``) and segmentation phantoms of seeds 300-307
and 400-411 (their truth label meshed; the image is the phantom's synthetic CT). Writes
``ostium_ct_profile.md``: for each, the reference's distance from the tip along the centreline
and the necks from the surface and from the CT.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

#: Myocardium, HU (CLINICAL.md: about 50-150 HU).
MYOCARDIUM_HU = 100.0


def lumen_profile(image, profile: dict, half_mm: float = 30.0, pixel_mm: float = 0.5):
    """``(area mm^2 (m,), solidity (m,), blood HU, threshold HU)`` of the contrast lumen's
    section around each centreline point of ``profile`` (NaN where it is wider than the window)."""
    from scipy import ndimage
    from scipy.spatial import ConvexHull, QhullError

    from laa_core.surface.plane import Plane
    from laa_core.surface.reslice import sample_plane

    imgs = []
    for c, t in zip(profile["center"], profile["tangent"]):
        u, v = Plane(c, t).basis()
        imgs.append(sample_plane(image, c, u, v, half_mm, pixel_mm))
    mid = imgs[0].shape[0] // 2
    centre_hu = [im[mid, mid] for im in imgs]
    blood = float(np.median(centre_hu[: max(5, len(centre_hu) // 3)]))
    thr = 0.5 * (blood + MYOCARDIUM_HU)
    areas, sols = [], []
    for im in imgs:
        lab, _ = ndimage.label(im > thr)
        k = lab[mid, mid]
        m = lab == k
        if k == 0 or m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any():
            areas.append(np.nan)
            sols.append(np.nan)
            continue
        a = float(m.sum()) * pixel_mm ** 2
        try:
            hull = float(ConvexHull(np.argwhere(m) * pixel_mm).volume)
        except QhullError:
            hull = a
        areas.append(a)
        sols.append(min(1.0, a / max(hull, 1e-9)))
    return np.asarray(areas), np.asarray(sols), blood, thr


def case(name, image, atrium, ref) -> dict:
    from laa_core.surface import ostium as O
    from laa_core.surface import propose_plane
    from laa_core.surface.topology import cap_holes, vertex_graph

    plane = propose_plane(atrium)
    cap, _ = cap_holes(atrium)
    tip = int(np.argmin(np.linalg.norm(cap.verts - np.asarray(plane.meta["apex"]), axis=1)))
    prof = O.branch_profile(cap, tip, vertex_graph(cap), stop_early=False, max_len=70)
    area, sol, blood, thr = lumen_profile(image, prof)
    ct_neck = O.find_ostium({"s": prof["s"], "area": area, "solidity": sol})
    surf = O.find_ostium(prof)
    s = prof["s"]
    ref_s = float(s[np.argmin(np.linalg.norm(prof["center"] - np.asarray(ref["origin"]), axis=1))])
    return {"case": name, "ref_s": ref_s, "surface_s": float(s[surf["index"]]), "surface_rule": surf["rule"],
            "ct_s": float(s[ct_neck["index"]]), "ct_rule": ct_neck["rule"], "blood_hu": blood, "thr_hu": thr}


def main():
    import json

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    import bench_ostium as b

    from laa_core.io.scan import load_scan
    from laa_core.segmentation.phantoms import FAMILIES, make_phantom
    from laa_core.surface import mask_to_mesh

    rows = []
    ct = b.SHARED / "ct" / "cta_heart_crop.nii.gz"
    if ct.exists():
        with tempfile.TemporaryDirectory() as tmp:
            atrium, _, _ = b.ct_atrium(Path(tmp))
        ref = next(c for c in b.REF["cases"] if c["case"] == "ct_cnn")
        rows.append(case("ct_cnn (reader)", load_scan(ct).image, atrium, ref))
        print(json.dumps(rows[-1]), flush=True)
    for seed in list(range(300, 308)) + list(range(400, 412)):
        fam = FAMILIES[(seed % 100) % len(FAMILIES)]
        image, label, truth = make_phantom(seed, spacing=1.5, source="synthetic", family=fam)
        ref = {"origin": list(truth.meta["ostium_origin"]), "normal": list(truth.meta["ostium_normal"])}
        rows.append(case(f"phantom_{seed}_{fam} (truth)", image, mask_to_mesh(label), ref))
        print(json.dumps(rows[-1]), flush=True)
    lines = ["| case | reference s mm | surface neck s mm (rule) | CT lumen neck s mm (rule) | blood / threshold HU |",
             "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['ref_s']:.0f} | {r['surface_s']:.0f} ({r['surface_rule']}) | "
                     f"{r['ct_s']:.0f} ({r['ct_rule']}) | {r['blood_hu']:.0f} / {r['thr_hu']:.0f} |")
    near = lambda k: sum(abs(r[k] - r["ref_s"]) <= 4.0 for r in rows)  # noqa: E731
    summary = (f"\n{len(rows)} cases: the surface's neck within 4 mm of the reference along the centreline on "
               f"{near('surface_s')}, the CT lumen's on {near('ct_s')}.\n")
    text = "# The neck from the CT's contrast lumen (benchmarks/bench_ostium_ct.py)\n\n" + "\n".join(lines) + "\n" + summary
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ostium_ct_profile.md").write_text(text)


if __name__ == "__main__":
    main()
