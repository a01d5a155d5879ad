"""Development harness for the ostium rules (issue 12): every development case's proposal,
with the features a new rule would use, to a JSON-lines file, so that rules can be
compared offline without running the search again.

    .venv/bin/python benchmarks/dev_ostium_features.py --out /tmp/dev.jsonl [--sets bench,h1,h2,h3,noapp]

Development sets: the benchmark (``bench_ostium.py``, without the CT through the CNN),
held-out 1 (``--heldout``, without the CT through the CNN), held-out sets 2 and 3 (frozen
once, development data since), and the clean atria without an appendage made for
development (:func:`noappendage_dev_cases`). Never the frozen set 4.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_ostium as B  # noqa: E402


def noappendage_dev_cases():
    """Clean atria without an appendage for development, from every base that allows it:
    the appendage cut off exactly along the reader's plane and closed flat
    (``bench_ostium_heldout4.amputate`` with height 0), rotated; set 3's fan-capped removal
    (:func:`bench_ostium_heldout3.without_appendage`) where it leaves one opening, scaled
    by 1.1; and phantoms of development seeds (300-311) meshed without the appendage label."""
    import bench_ostium_heldout2 as H2
    import bench_ostium_heldout3 as H3
    import bench_ostium_heldout4 as H4
    from laa_core.segmentation.phantoms import FAMILIES, make_phantom
    from laa_core.surface import mask_to_mesh

    for name, mesh, ref in H2.bases():
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        body = H4.amputate(mesh, o, n, 0.0)
        if body is not None:
            R = B._rotation(B._seed(name, 11))
            yield f"{name}~flatcut-no_laa", H2._apply(body, lambda p: p @ R.T), None, False
        body = H3.without_appendage(mesh, ref)
        if body is not None:
            yield f"{name}~fan1.1-no_laa", H2._apply(body, H2.uniform(body.verts.mean(axis=0), 1.1)), None, False
    for k in range(12):
        _, label, _ = make_phantom(300 + k, spacing=1.5, source="synthetic", family=FAMILIES[k % len(FAMILIES)])
        yield f"phantom_{300 + k}~body_only-no_laa", mask_to_mesh(label, labels=(1,)), None, False


def dev_cases(sets):
    import bench_ostium_heldout2 as H2
    import bench_ostium_heldout3 as H3

    data = json.loads((ROOT / "benchmarks" / "ostium_reference.json").read_text())
    if "bench" in sets:
        for name, mesh, ref in B.shared_cases():
            yield "bench", name, mesh, ref, True
            if name not in ("kit_la_mri", "asc2018_06SR5_la", "kit_ssm_la_05", "kit_ssm_la_07"):
                continue
            m2, r2 = B._transform(mesh, ref, B._rotation(B._seed(name)), np.array([120.0, -40.0, 300.0]))
            yield "bench", f"{name}+rotated", m2, r2, True
            yield "bench", f"{name}+remeshed", B._remesh(mesh), ref, True
            yield "bench", f"{name}+scaled0.8", *B._transform(mesh, ref, scale=0.8), True
            yield "bench", f"{name}+hole_at_tip", B._punch_hole(mesh, B._tip_of(mesh, ref)), ref, True
            yield "bench", f"{name}-no_laa", B._without_appendage(mesh, ref), None, False
        for name, mesh, ref, _ in B.phantom_cases(8):
            yield "bench", name, mesh, ref, True
    if "h1" in sets:
        # Without the CT through the CNN (minutes of CPU): the shared data seen through a
        # folder that holds only its meshes.
        saved = B.SHARED
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "shared").mkdir()
            (Path(tmp) / "shared" / "la_meshes").symlink_to(saved / "la_meshes")
            B.SHARED = Path(tmp) / "shared"
            try:
                for name, mesh, ref in B.heldout_cases(Path(tmp)):
                    yield "h1", name, mesh, ref, True
            finally:
                B.SHARED = saved
    if "h2" in sets:
        for nm, m, r, has in H2.cases():
            yield "h2", nm, m, H2.frozen_reference(data, "heldout2", nm, m, r, check_faces=False), has
    if "h3" in sets:
        for nm, m, r, has in H3.cases():
            yield "h3", nm, m, H2.frozen_reference(data, "heldout3", nm, m, r), has
    if "noapp" in sets:
        for nm, m, r, has in noappendage_dev_cases():
            yield "noapp", nm, m, r, has


def run_case(mesh, ref, has_laa):
    """The import's path on one case, with the proposal's meta kept."""
    from laa_core.surface import clip_laa, measure_laa, propose_plane
    from laa_core.surface.errors import SurfaceError
    from laa_core.surface.ostium import assess_cut
    from laa_core.surface.plausibility import prepare_atrium

    row = {}
    t0 = time.process_time()
    try:
        mesh, _ = prepare_atrium(mesh)
        plane = propose_plane(mesh)
    except SurfaceError as exc:
        row.update(stage="propose", why=str(exc)[:160], cpu_s=time.process_time() - t0)
        return row
    meta = plane.meta
    keep = ("confidence", "reason", "rule", "neck_s_mm", "waist_s_mm", "tilt_deg", "size_scale",
            "profile_s", "profile_area", "candidates", "apex", "neck_point", "neck_axis")
    row.update({k: meta.get(k) for k in keep})
    row["origin"], row["normal"] = plane.origin.tolist(), plane.normal.tolist()
    if ref is not None and ref.get("normal") is not None:
        row["err_mm"] = float(np.linalg.norm(plane.origin - np.asarray(ref["origin"])))
        row["ang_deg"] = float(np.degrees(np.arccos(np.clip(abs(plane.normal @ np.asarray(ref["normal"])), 0, 1))))
    try:
        laa = clip_laa(mesh, plane)
        m = measure_laa(laa, plane)
        v = assess_cut(plane, m)
    except SurfaceError as exc:
        row.update(stage="clip", why=str(exc)[:160], cpu_s=time.process_time() - t0)
        return row
    row.update(stage="cut", measurements={k: m.get(k) for k in (
        "volume_ml", "ostium_dmin_mm", "ostium_dmax_mm", "depth_mm", "ostium_solidity", "ostium_area_mm2")},
        verdict=v, cpu_s=time.process_time() - t0)
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--sets", default="bench,h1,h2,h3,noapp")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    sets = set(args.sets.split(","))
    t0 = time.process_time()
    with open(args.out, "w") as fh:
        for st, nm, m, r, has in dev_cases(sets):
            row = {"set": st, "case": nm, "has_laa": has, **run_case(m, r, has)}
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            print(st, nm, row.get("stage"), round(row.get("err_mm", -1), 1), row.get("verdict", {}).get("refused"),
                  flush=True)
    print(f"CPU {time.process_time() - t0:.0f} s")


if __name__ == "__main__":
    main()
