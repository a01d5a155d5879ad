"""A fifth frozen held-out set for the ostium (issue 12, end of session 7): bumps, axial scalings, oblique cuts.

    .venv/bin/python benchmarks/bench_ostium_heldout5.py [--write-reference] [--render all|bad|none]

Made after session 7's changes and kept untouched for the next session: its reference planes
written to ``benchmarks/ostium_reference.json`` (``"heldout5"``) before the method ran on it,
then run once with session 7's final code ("before"). Not used for tuning. Its operations,
and the combinations, are ones none of sets 1-4 uses (see ``bench_ostium_heldout4.py``'s
docstring for theirs):

- **anisotropic scaling along the appendage's own axis** (the reader's normal, factor
  0.80-0.88 or 1.15-1.25 about the reader's origin; even bases) or **across it** (a direction in
  the reader's plane; odd bases), combined with set 4's twist (set 2's scalings were along the
  axes of a random frame);
- **bumps and dents on the body**: 3-5 Gaussian displacements along the surface normal
  (+-2.5-4.5 mm, width 4-7 mm) centred 35 mm (or the farthest tenth) from the reader's origin,
  the tip and the openings (set 3's free-form warp moves space, not the wall along its normal),
  then quadric decimation to 1,500-2,200 triangles (coarser than any earlier set's 2,500+);
- **noise along the normals** (0.3-0.5 mm; set 2's was isotropic 0.25 mm) with a taper and a
  mirror (set 4 used them apart, the mirror only with the sine warp);
- set 2's **bend combined with set 3's shear**, with a **large hole** (7-10 mm) on the body and
  a 2-3 mm hole on the appendage's wall at 60-75 % of its depth (earlier: tip, half-way,
  a quarter to a third);
- **atria without an appendage made by an oblique cut**: the appendage cut off along the
  reader's plane tilted by 15-25 deg (and moved by -2..+3 mm), closed by a flat ring cap,
  noise along the normals, decimated to 1,800-2,500 triangles and scaled along the cut's
  normal (every base where such a cut separates the appendage cleanly); and four phantoms (seeds 710-713) cut the same way along their
  true ostium (set 4's phantoms were meshed without their appendage label).

Ten segmentation phantoms of new seeds (700-709) get either an axial scaling with coarse
decimation or bumps, normal noise and a mirror. The reference plane moves with the warp
(origin f(o), normal J^-T n, :meth:`bench_ostium_heldout2.Warp.plane`); decimation, noise,
bumps (none within 20 mm of the plane's origin) and holes keep it. Results:
``results/ostium_bench_heldout5_before.md``; renders (``--render bad``) in
``results/ostium/heldout5/``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_ostium as B  # noqa: E402
import bench_ostium_heldout2 as H2  # noqa: E402
import bench_ostium_heldout3 as H3  # noqa: E402
import bench_ostium_heldout4 as H4  # noqa: E402
from laa_core.surface.topology import vertex_normals as _vertex_normals  # noqa: E402


def _rng(name: str) -> np.random.Generator:
    return H2.seeded_rng("heldout5", name)


def axis_scale(origin, axis, s):
    """Scaling by ``s`` along the unit ``axis`` about ``origin`` (identity across it)."""
    o, a = np.asarray(origin, float), H2._unit(axis)
    return lambda p: p + (s - 1.0) * ((p - o) @ a)[:, None] * a


def _across(n, rng):
    return H2._unit(np.cross(n, rng.normal(size=3)))


def tilt(n, rng, deg=(15.0, 25.0)):
    """``n`` turned by 15-25 deg about a random axis across it."""
    ang = np.radians(rng.uniform(*deg))
    return H2._rodrigues(_across(n, rng), np.array([ang]))[0] @ n, float(np.degrees(ang))


def normal_noise(mesh, sigma, rng):
    from laa_core.io.mesh import TriMesh

    return TriMesh(mesh.verts + rng.normal(scale=sigma, size=(mesh.n_verts, 1)) * _vertex_normals(mesh),
                   mesh.faces.copy())


def bumps(mesh, o, tip, rng, k=(3, 6), amp=(2.5, 4.5), width=(4.0, 7.0)):
    """3-5 Gaussian bumps (+) or dents (-) along the vertex normals, centred away from ``o``,
    ``tip`` and the openings (:func:`bench_ostium_heldout2._far_vertex`, 35 mm)."""
    from laa_core.io.mesh import TriMesh

    vn = _vertex_normals(mesh)
    disp = np.zeros(mesh.n_verts)
    for _ in range(int(rng.integers(*k))):
        c = H2._far_vertex(mesh, [o, tip], 35.0, rng)
        s = rng.uniform(*width)
        disp += rng.choice([-1.0, 1.0]) * rng.uniform(*amp) * np.exp(-np.sum((mesh.verts - c) ** 2, axis=1) / (2 * s * s))
    near = np.linalg.norm(mesh.verts - o, axis=1) < 20.0
    disp[near] = 0.0  # the reader's plane stays exact
    return TriMesh(mesh.verts + disp[:, None] * vn, mesh.faces.copy())


def _ref(w, o, n):
    return dict(zip(("origin", "normal"), w.plane(o, n)))


def _oblique_body(mesh, o, n, rng, deg=(15.0, 25.0), offset=(-2.0, 3.0)):
    """The atrium with its appendage cut off along the plane through o + shift n with normal
    ``n`` tilted by ``deg`` (15-25 deg), ``shift`` first drawn in ``offset`` mm, flat ring cap;
    (body, tilt deg, shift mm, the cut's unit normal) or None."""
    off = float(rng.uniform(*offset))
    for _ in range(3):  # a new tilt when no shift separates the appendage cleanly
        nt, tdeg = tilt(n, rng, deg)
        for shift in (off, off + 1.5, off - 1.5, 0.0, 3.0):
            body = H4.amputate(mesh, o + shift * n, nt, 0.0)
            if body is not None:
                return body, tdeg, shift, nt
    return None


def cases():
    """(name, mesh, ref dict with origin/normal or None, has_laa)."""
    from laa_core.surface.meshing import decimate

    for k, (name, mesh, ref) in enumerate(H2.bases()):
        o, n, c, span, tip, depth = H2.base_frame(mesh, ref)

        rng = _rng(name + "axial")
        s = float(rng.uniform(0.80, 0.88) if rng.random() < 0.5 else rng.uniform(1.15, 1.25))
        ax, what = (n, "along") if k % 2 == 0 else (_across(n, rng), "across")
        w = H2.Warp().add(axis_scale(o, ax, s)).add(H4.twist(c, span, rng)).add(H2.rigid(rng))
        yield f"{name}~{what}{s:.2f}_twist", H4.apply(mesh, w), _ref(w, o, n), True

        rng = _rng(name + "bumps")
        nf = int(rng.integers(1500, 2200))
        m = decimate(bumps(mesh, o, tip, rng), nf)
        w = H2.Warp().add(H2.rigid(rng))
        yield f"{name}~bumps_coarse{nf}", H4.apply(m, w), _ref(w, o, n), True

        rng = _rng(name + "nnoise")
        m = normal_noise(mesh, float(rng.uniform(0.3, 0.5)), rng)
        w = H2.Warp().add(H4.taper(c, span, rng)).add(H4.mirror(c, rng)).add(H2.rigid(rng))
        yield f"{name}~nnoise_taper_mirror", H4.apply(m, w), _ref(w, o, n), True

        rng = _rng(name + "bendshear")
        m = B._punch_hole(mesh, H2._far_vertex(mesh, [o, tip], 35.0, rng), float(rng.uniform(7.0, 10.0)))
        m = B._punch_hole(m, H3._vertex_at(m, o, n, 0.60 * depth, 0.75 * depth, rng, max_off=40.0),
                          float(rng.uniform(2.0, 3.0)))
        w = H2.Warp().add(H2.bend(c, span, rng)).add(H3.shear(c, rng)).add(H2.rigid(rng))
        yield f"{name}~bend_shear_bighole", H4.apply(m, w), _ref(w, o, n), True

    for name, mesh, ref in H2.bases():
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        rng = _rng(name + "nolaa")
        got = _oblique_body(mesh, o, n, rng)
        if got is None:
            continue
        body, deg, shift, _ = got
        body = decimate(normal_noise(body, 0.3, rng), int(rng.integers(1800, 2500)))
        w = H2.Warp().add(axis_scale(body.verts.mean(axis=0), n, float(rng.uniform(0.85, 1.2)))).add(H2.rigid(rng))
        yield f"{name}~oblique{deg:.0f}_cut{shift:+.1f}-no_laa", H4.apply(body, w), None, False

    from laa_core.segmentation.phantoms import FAMILIES

    for k in range(10):
        fam = FAMILIES[k % len(FAMILIES)]
        mesh, o, n = H3.phantom_with_truth(700 + k, fam)
        rng = _rng(f"phantom{700 + k}")
        c, span = mesh.verts.mean(axis=0), float(np.ptp(mesh.verts, axis=0).max())
        if k % 2 == 0:
            s = float(rng.uniform(0.80, 0.88) if rng.random() < 0.5 else rng.uniform(1.15, 1.25))
            w = H2.Warp().add(axis_scale(o, n, s)).add(H2.rigid(rng))
            m, tag = decimate(mesh, int(rng.integers(1500, 2200))), f"along{s:.2f}_coarse"
        else:
            tip = B._tip_of(mesh, {"origin": o, "normal": n})
            m = normal_noise(bumps(mesh, o, tip, rng), 0.4, rng)
            w = H2.Warp().add(H4.mirror(c, rng)).add(H2.rigid(rng))
            tag = "bumps_nnoise_mirror"
        yield f"phantom_{700 + k}_{fam}~{tag}", H4.apply(m, w), _ref(w, o, n), True
    for k in range(4):
        fam = FAMILIES[k % len(FAMILIES)]
        mesh, o, n = H3.phantom_with_truth(710 + k, fam)
        rng = _rng(f"phantom{710 + k}nolaa")
        got = _oblique_body(mesh, o, n, rng)
        if got is None:
            continue
        body, deg, shift, _ = got
        w = H2.Warp().add(H2.rigid(rng))
        yield f"phantom_{710 + k}~oblique{deg:.0f}_cut{shift:+.1f}-no_laa", H4.apply(normal_noise(body, 0.3, rng), w), None, False


def main():
    H3.frozen_main("heldout5", "Frozen held-out set 5 (benchmarks/bench_ostium_heldout5.py, issue 12 end of session 7): "
                   "the reader planes of the base atria (and the phantoms' true ostia) carried through each "
                   "variant's warp (origin f(o), normal J^-T n); written before the method was run on these variants.",
                   cases, "Ostium benchmark, frozen held-out set 5 (bench_ostium_heldout5.py)")


if __name__ == "__main__":
    main()
