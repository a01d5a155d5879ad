"""A second frozen held-out set for the ostium (issue 12, session 5): smooth non-linear warps.

    .venv/bin/python benchmarks/bench_ostium_heldout2.py [--write-reference] [--no-render]

Made before the session's changes to the method and not looked at while making them (run
once at the end). Each base atrium (the nine shared atria and the shipped real-CT fixture)
gets five variants, each a seeded combination of operations that none of the earlier sets
uses (``bench_ostium.py`` has only rigid moves, uniform scaling, re-meshing at one density,
decimation and one hole):

- ``bend``: a smooth bend (points rotated about an axis through the atrium's centre by an
  angle growing linearly along another direction, up to +-12 deg at the atrium's ends),
  then an anisotropic scaling (0.85-1.3 per axis, in a random frame) and a rotation;
- ``swell``: the appendage swollen radially about its axis (x 1.15-1.3, smoothly from 4 mm
  beyond the reader's plane, fading out 30 mm off the axis), isotropic re-meshing at
  1.0-2.6 mm and vertex noise (0.25 mm);
- ``taubin_holes``: Taubin smoothing (10 steps), a hole of 2.5-6 mm radius 3-12 mm from the
  tip, a second on the body wall far from the appendage and the openings (45 mm, or
  the farthest tenth of the surface), an anisotropic scaling;
- ``squash``: an anisotropic scaling with one axis at 1.25-1.3 and another at 0.85-0.9, a
  quadric decimation to 3,000-9,000 triangles and a rotation;
- ``small_bend``: a uniform scaling by 0.85-0.9, a bend the other way and a hole in the mid
  appendage wall (radius 2-3 mm, half-way along the reader's depth).

Plus four atria with the appendage cut off and capped, bent and scaled: they must be
refused.

The reference plane moves with the warp: origin -> f(origin), normal -> J^-T n (J the warp's
Jacobian at the origin, by central differences); operations that do not move the surface
(re-meshing, smoothing, noise, holes) keep it. The swelling is zero on and behind the plane,
so it keeps the plane. ``--write-reference`` stores the planes in
``benchmarks/ostium_reference.json`` under ``"heldout2"``; a run checks that the recomputed
planes match them (the set is frozen). Results: ``results/ostium_bench_heldout2.md``,
renders in ``results/ostium/heldout2/``.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_ostium as B  # noqa: E402

REF_PATH = ROOT / "benchmarks" / "ostium_reference.json"


def seeded_rng(set_key: str, name: str) -> np.random.Generator:
    """The random generator of variant ``name`` of held-out set ``set_key`` (the same in every run)."""
    return np.random.default_rng(zlib.crc32((set_key + ":" + name).encode()))


def _rng(name: str) -> np.random.Generator:
    return seeded_rng("heldout2", name)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _rodrigues(axis: np.ndarray, ang: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations by ``ang`` (rad, (n,)) about the unit ``axis``."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(ang)[:, None, None], np.cos(ang)[:, None, None]
    return np.eye(3)[None] + s * k[None] + (1 - c) * (k @ k)[None]


class Warp:
    """A point map f: (n, 3) -> (n, 3) in mm, composed of steps."""

    def __init__(self):
        self.steps = []

    def add(self, f):
        self.steps.append(f)
        return self

    def __call__(self, p):
        p = np.asarray(p, float)
        for f in self.steps:
            p = f(p)
        return p

    def plane(self, origin, normal, h=0.05):
        o = np.asarray(origin, float)
        J = np.stack([(self(o[None] + h * e)[0] - self(o[None] - h * e)[0]) / (2 * h) for e in np.eye(3)], axis=1)
        return self(o[None])[0], _unit(np.linalg.solve(J.T, np.asarray(normal, float)))


def bend(center, span, rng, max_deg=12.0, sign=None):
    """Rotate about ``axis`` through ``center`` by an angle linear in the position along ``u``."""
    axis = _unit(rng.normal(size=3))
    u = _unit(np.cross(axis, rng.normal(size=3)))
    k = np.radians(max_deg) / (0.5 * span) * (sign if sign is not None else rng.choice([-1.0, 1.0]))

    def f(p):
        t = (p - center) @ u
        R = _rodrigues(axis, k * t)
        return center + np.einsum("nij,nj->ni", R, p - center)
    return f


def aniso(center, rng, lo=0.85, hi=1.3, fixed=None):
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    s = np.asarray(fixed) if fixed is not None else rng.uniform(lo, hi, size=3)
    A = Q @ np.diag(s) @ Q.T
    return (lambda p: center + (p - center) @ A.T), s


def rigid(rng):
    R = B._rotation(int(rng.integers(1 << 30)))
    t = rng.uniform(-150, 150, size=3)
    return lambda p: p @ R.T + t


def uniform(center, s):
    return lambda p: center + s * (p - center)


def swell(origin, normal, factor, start=4.0, ramp=12.0, r_fade=(20.0, 30.0)):
    """Radial growth about the appendage axis beyond the plane; identity on and behind it."""
    o, n = np.asarray(origin, float), _unit(normal)

    def smooth(x):
        x = np.clip(x, 0, 1)
        return x * x * (3 - 2 * x)

    def f(p):
        d = (p - o) @ n
        rad = (p - o) - d[:, None] * n
        r = np.linalg.norm(rad, axis=1)
        w = smooth((d - start) / ramp) * (1 - smooth((r - r_fade[0]) / (r_fade[1] - r_fade[0])))
        return p + ((factor - 1.0) * w)[:, None] * rad
    return f


def _apply(mesh, f):
    from laa_core.io.mesh import TriMesh

    return TriMesh(f(mesh.verts), mesh.faces.copy())


def _pml(mesh, op, **kw):
    import pymeshlab

    from laa_core.io.mesh import TriMesh

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.verts, face_matrix=mesh.faces.astype(np.int32)))
    getattr(ms, op)(**kw)
    m = ms.current_mesh()
    return TriMesh(np.asarray(m.vertex_matrix(), float), np.asarray(m.face_matrix(), np.int64))


def _noise(mesh, sigma, rng):
    from laa_core.io.mesh import TriMesh

    return TriMesh(mesh.verts + rng.normal(scale=sigma, size=mesh.verts.shape), mesh.faces.copy())


def _far_vertex(mesh, away_from, min_mm, rng):
    from laa_core.surface.topology import boundary_loops

    pts = [np.asarray(a) for a in away_from] + [mesh.verts[b].mean(axis=0) for b in boundary_loops(mesh)]
    d = np.min([np.linalg.norm(mesh.verts - p, axis=1) for p in pts], axis=0)
    cand = np.flatnonzero(d > min(min_mm, float(np.quantile(d, 0.9))))
    return mesh.verts[int(rng.choice(cand))]


def bases():
    from laa_core.io.mesh import load_mesh

    for name, mesh, ref in B.shared_cases():
        yield name, mesh, ref
    ref = next(c for c in B.REF["cases"] if c["case"] == "ct_cnn")
    yield "ct_fixture", load_mesh(ROOT / "tests" / "data" / "real_ct_atrium.vtp"), ref


def base_frame(mesh, ref):
    """A base atrium's frame for its variants: the reader's origin o (mm) and unit normal n, the
    vertex centroid c, the largest bounding-box side span (mm), the appendage tip (mm) and the
    tip's depth along n (mm)."""
    o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
    tip = B._tip_of(mesh, ref)
    return o, n, mesh.verts.mean(axis=0), float(np.ptp(mesh.verts, axis=0).max()), tip, float((tip - o) @ n)


def cases():
    """(name, mesh, ref dict with origin/normal or None, has_laa)."""
    for name, mesh, ref in bases():
        o, n, c, span, tip, depth = base_frame(mesh, ref)

        rng = _rng(name + "bend")
        a, _ = aniso(c, rng)
        w = Warp().add(bend(c, span, rng)).add(a).add(rigid(rng))
        yield f"{name}~bend", _apply(mesh, w), dict(zip(("origin", "normal"), w.plane(o, n))), True

        rng = _rng(name + "swell")
        m = _apply(mesh, swell(o, n, rng.uniform(1.15, 1.3)))
        h = float(rng.uniform(1.0, 2.6))
        m = _pml(m, "meshing_isotropic_explicit_remeshing", iterations=4, targetlen=__import__("pymeshlab").PureValue(h))
        m = _noise(m, 0.25, rng)
        yield f"{name}~swell_remesh{h:.1f}", m, {"origin": o, "normal": n}, True

        rng = _rng(name + "taubin")
        m = _pml(mesh, "apply_coord_taubin_smoothing", stepsmoothnum=10)
        dtip = float(rng.uniform(3.0, min(12.0, 0.4 * depth)))
        p = tip - dtip * n
        m = B._punch_hole(m, m.verts[int(np.argmin(np.linalg.norm(m.verts - p, axis=1)))], float(rng.uniform(2.5, 6.0)))
        m = B._punch_hole(m, _far_vertex(m, [o, tip], 45.0, rng), float(rng.uniform(3.0, 6.0)))
        a, _ = aniso(c, rng)
        w = Warp().add(a)
        yield f"{name}~taubin_holes", _apply(m, w), dict(zip(("origin", "normal"), w.plane(o, n))), True

        rng = _rng(name + "squash")
        s = np.array([rng.uniform(1.25, 1.3), rng.uniform(0.85, 0.9), rng.uniform(0.95, 1.1)])
        a, _ = aniso(c, rng, fixed=rng.permutation(s))
        nf = int(rng.integers(3000, 9000))
        from laa_core.surface.meshing import decimate

        w = Warp().add(a).add(rigid(rng))
        yield f"{name}~squash_dec{nf // 1000}k", _apply(decimate(mesh, nf), w), dict(zip(("origin", "normal"), w.plane(o, n))), True

        rng = _rng(name + "small")
        w = Warp().add(uniform(c, rng.uniform(0.85, 0.9))).add(bend(c, span, rng, 10.0, sign=-1.0))
        p = o + 0.5 * depth * n
        near = np.linalg.norm(mesh.verts - p, axis=1)
        side = mesh.verts[int(np.argmin(np.where(np.abs((mesh.verts - p) @ n) < 2.0, near, np.inf)))]
        m = B._punch_hole(mesh, side, float(rng.uniform(2.0, 3.0)))
        yield f"{name}~small_bend_sidehole", _apply(m, w), dict(zip(("origin", "normal"), w.plane(o, n))), True

    for name, mesh, ref in bases():
        if name not in ("kit_ssm_la_05", "kit_ssm_la_07", "kit_la_mri", "asc2018_06SR5_la"):
            continue
        rng = _rng(name + "nolaa")
        body = B._without_appendage(mesh, ref)
        c = body.verts.mean(axis=0)
        a, _ = aniso(c, rng)
        w = Warp().add(bend(c, float(np.ptp(body.verts, axis=0).max()), rng)).add(a).add(rigid(rng))
        yield f"{name}~bend-no_laa", _apply(body, w), None, False


def write_frozen(data: dict, key: str, about: str, variants) -> None:
    """Store the reference planes of ``variants`` ((name, mesh, ref or None, has_laa)) under
    ``data[key]`` and write ``data`` to :data:`REF_PATH` (once, before the method runs on them)."""
    data[key] = {"about": about, "cases": [
        {"case": nm, "has_laa": has,
         "origin": None if r is None else [round(float(x), 3) for x in r["origin"]],
         "normal": None if r is None else [round(float(x), 4) for x in r["normal"]],
         "n_faces": int(m.n_faces)} for nm, m, r, has in variants]}
    REF_PATH.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {len(data[key]['cases'])} reference planes to {REF_PATH}")


def frozen_reference(data: dict, key: str, name: str, mesh, ref, check_faces: bool = True):
    """The stored (frozen) reference plane of variant ``name`` of ``data[key]``, after checking
    that the recomputed ``ref`` (and, with ``check_faces``, the mesh's size) still match it."""
    fz = next(c for c in data[key]["cases"] if c["case"] == name)
    if check_faces:
        assert fz["n_faces"] == mesh.n_faces, name
    if ref is None:
        return None
    assert np.allclose(fz["origin"], ref["origin"], atol=0.01) and np.allclose(fz["normal"], ref["normal"], atol=1e-3), name
    return {"origin": fz["origin"], "normal": fz["normal"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--no-render", action="store_true")
    ap.add_argument("--write-reference", action="store_true",
                    help="store the warped reader planes (do this once, before any run of the method)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    data = json.loads(REF_PATH.read_text())
    if args.write_reference:
        write_frozen(data, "heldout2",
                     "Frozen held-out set 2 (benchmarks/bench_ostium_heldout2.py): the reader planes of the base "
                     "atria carried through each variant's warp (origin f(o), normal J^-T n); written before the "
                     "method was run on these variants.", cases())
        return
    rows = []
    for nm, m, r, has in cases():
        r = frozen_reference(data, "heldout2", nm, m, r, check_faces=False)
        row = B.evaluate(nm, m, r, has_laa=has, out_dir=args.out / "ostium" / "heldout2", render=not args.no_render)
        rows.append(row)
        print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    B._write(args.out / "ostium_bench_heldout2.md", "Ostium benchmark, frozen held-out set 2 (bench_ostium_heldout2.py)", rows)


if __name__ == "__main__":
    main()
