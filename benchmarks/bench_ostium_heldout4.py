"""A fourth frozen held-out set for the ostium (issue 12, session 7): other warps, remeshers, veins.

    .venv/bin/python benchmarks/bench_ostium_heldout4.py [--write-reference] [--render all|bad|none]

Made before session 7 changed the method, its reference planes written to
``benchmarks/ostium_reference.json`` (``"heldout4"``) before the method ran on it; run once
at the start (main's code, "before") and once at the end. Not used for tuning. Its
operations are ones none of sets 1-3 uses (``bench_ostium.py``: rigid moves, uniform
scaling, pymeshlab isotropic re-meshing at 1.6/2.2 mm, quadric decimation, a hole at the
tip, an appendage cut off by deleting faces; ``bench_ostium_heldout2.py``: bends, axis-aligned
anisotropic scalings in a random frame, radial swelling, isotropic re-meshing 1.0-2.6 mm,
Taubin smoothing, holes at the tip / half-way / on the body; ``bench_ostium_heldout3.py``:
Gaussian free-form warps, shears, vtkDecimatePro, windowed-sinc, Loop + Laplacian, coarse
quadric + butterfly, holes near the neck / scattered / on the appendage's side, appendages
removed as one fan-capped opening):

- other **warp families**: a *twist* (a rotation about an axis through the atrium's centre by
  an angle growing linearly along that same axis, +-10-16 deg at the atrium's ends; set 2's
  bend rotates about an axis by an angle growing along a direction across it), a *taper*
  (scaling across an axis by a factor varying linearly along it, 1 -+ 0.15-0.25 at the ends),
  a *sinusoidal* field (three plane waves, wavelength 50-90 mm, gradient <= 0.3 in all), and a
  *mirror* (reflection in a random plane, faces flipped; the method uses no handedness: it
  finds protrusions by geodesics and sections, which a reflection maps onto themselves);
- other **remeshers / resolutions**: isotropic re-meshing at 0.8-0.95 mm edges (finer than
  any earlier set's 1.0-2.6 mm), VTK's linear (mid-point) subdivision of a 6,000-triangle copy (flat
  facets at ~24k triangles), pymeshlab's HC-Laplacian smoothing;
- **veins at other lengths**: every cut vein extended by 4-10 mm (its loop extruded along its
  axis), or every cut vein capped flat (as pipelines that close the veins deliver them);
- another **hole pattern**: a 2-3 mm hole on the neck ring itself (within 1.5 mm of the
  reader's plane, on the wall);
- **atria without an appendage, from every base**: the appendage cut off exactly along the
  reader's plane moved by -3..+4 mm (a short stump left on some), the opening closed by a
  domed or dimpled cap (rings, height -3..+3 mm; earlier sets used a flat fan), then warped
  (twist / taper / sine) and re-meshed; and four phantoms (seeds 610-613) meshed without their
  appendage label.

Each base atrium (the nine shared atria and the shipped real-CT fixture) gets four variants
(``twist_fine``, ``taper_subdiv_neckring``, ``sine_mirror_veinext``, ``veincap_hc``); ten
segmentation phantoms of new seeds (600-609) get a twist or a sine warp and a remesher.
The reference plane moves with the warp (origin f(o), normal J^-T n by central differences,
:meth:`bench_ostium_heldout2.Warp.plane`); re-meshing, smoothing, holes and the veins keep it.
Units (cm, m) are not varied: the import refuses such atria by their size before the search
(tests/core/test_bad_inputs*.py), so they would test the import check, not the plane.
Results: ``results/ostium_bench_heldout4.md``; renders (``--render bad``: cuts that are not
ok) in ``results/ostium/heldout4/``.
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

#: Largest gradient norm of the sinusoidal displacement (dimensionless, < 1: one-to-one).
MAX_GRAD = 0.3


def _rng(name: str) -> np.random.Generator:
    return H2.seeded_rng("heldout4", name)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def twist(center, span, rng, deg=(10.0, 16.0)):
    """Rotation about a random axis ``a`` through ``center`` by an angle linear in ``(p - c) . a``."""
    a = _unit(rng.normal(size=3))
    k = np.radians(rng.uniform(*deg)) / (0.5 * span) * rng.choice([-1.0, 1.0])

    def f(p):
        t = (p - center) @ a
        R = H2._rodrigues(a, k * t)
        return center + np.einsum("nij,nj->ni", R, p - center)
    return f


def taper(center, span, rng, g=(0.15, 0.25)):
    """Scaling across a random axis ``a`` by ``1 + gain * t / (span / 2)``, ``t`` the position along it."""
    a = _unit(rng.normal(size=3))
    gain = rng.uniform(*g) * rng.choice([-1.0, 1.0])

    def f(p):
        q = p - center
        t = q @ a
        s = 1.0 + gain * np.clip(t / (0.5 * span), -1.0, 1.0)
        return center + t[:, None] * a + s[:, None] * (q - t[:, None] * a)
    return f


def sine(rng, n=3, wavelength=(50.0, 90.0), amp=(2.0, 4.0)):
    """Sum of ``n`` plane-wave displacements ``A_k sin(2 pi p . w_k / L_k + phi_k) e_k``; the
    amplitudes are scaled together so that the summed gradient bound stays <= :data:`MAX_GRAD`."""
    w = np.array([_unit(rng.normal(size=3)) for _ in range(n)])
    e = np.array([_unit(np.cross(wk, rng.normal(size=3))) for wk in w])
    L = rng.uniform(*wavelength, size=n)
    A = rng.uniform(*amp, size=n)
    bound = float(np.sum(A * 2 * np.pi / L))
    if bound > MAX_GRAD:
        A = A * (MAX_GRAD / bound)
    phi = rng.uniform(0, 2 * np.pi, size=n)

    def f(p):
        return p + (A[None] * np.sin(2 * np.pi * (p @ w.T) / L[None] + phi[None])) @ e
    return f


def mirror(center, rng):
    m = _unit(rng.normal(size=3))
    return lambda p: p - 2.0 * ((p - center) @ m)[:, None] * m


def apply(mesh, w):
    """``mesh`` moved by the warp ``w``; faces flipped when the warp reverses orientation."""
    from laa_core.io.mesh import TriMesh

    c = mesh.verts.mean(axis=0)
    h = 0.05
    J = np.stack([(w(c[None] + h * e)[0] - w(c[None] - h * e)[0]) / (2 * h) for e in np.eye(3)], axis=1)
    faces = mesh.faces[:, ::-1].copy() if np.linalg.det(J) < 0 else mesh.faces.copy()
    return TriMesh(w(mesh.verts), faces)


def fine_remesh(mesh, h):
    """pymeshlab's isotropic explicit re-meshing at ``h`` = 0.8-0.95 mm edges: finer than any
    earlier set (1.0-2.6 mm). (VTK's and pymeshlab's vertex clustering were tried first: they
    left non-manifold edges, non-orientable surfaces or up to 20 new holes on the shared atria.)"""
    import pymeshlab

    return H3._clean(H2._pml(mesh, "meshing_isotropic_explicit_remeshing", iterations=3,
                             targetlen=pymeshlab.PureValue(h)))


def linear_subdivision(mesh, n_faces=6000):
    from laa_core.surface.meshing import decimate

    m = decimate(mesh, n_faces) if mesh.n_faces > n_faces else mesh
    return H3._vtk(m, "vtkLinearSubdivisionFilter", SetNumberOfSubdivisions=1)


def hc_laplacian(mesh):
    return H3._clean(H2._pml(mesh, "apply_coord_hc_laplacian_smoothing"))


def _loop_axes(mesh, kinds=("vein",)):
    """(loop, centre (3,) mm, outward unit axis (3,), diameter mm) of every boundary loop the
    import reads as one of ``kinds`` (:func:`classify_openings`; None: every loop)."""
    from laa_core.surface.plausibility import _loop_frame, classify_openings
    from laa_core.surface.topology import boundary_loops

    loops = boundary_loops(mesh)
    kind = [op.kind for op in classify_openings(mesh)] if kinds is not None else [None] * len(loops)
    out = []
    for lp, k in zip(loops, kind):
        if kinds is not None and k not in kinds:
            continue
        c, n, d, _ = _loop_frame(mesh, lp)
        near = mesh.verts[np.linalg.norm(mesh.verts - c, axis=1) < max(d, 10.0)]
        inward = np.sign(np.mean((near - c) @ n)) or 1.0
        out.append((lp, c, -inward * n, d))
    return out


def _vein_loops(mesh):
    """(loop, outward unit axis) of every boundary loop the import reads as a cut vein."""
    return [(lp, ax) for lp, _, ax, _ in _loop_axes(mesh)]


def extend_veins(mesh, rng, length=(4.0, 10.0), step=1.5):
    """Every cut vein's loop extruded along its outward axis by 4-10 mm (rings ``step`` apart)."""
    from laa_core.io.mesh import TriMesh

    verts, faces = [mesh.verts], [mesh.faces]
    nv = mesh.n_verts
    for lp, out in _vein_loops(mesh):
        L = float(rng.uniform(*length))
        k = max(1, int(round(L / step)))
        prev = np.asarray(lp)
        for j in range(1, k + 1):
            ring = mesh.verts[lp] + (L * j / k) * out
            idx = np.arange(nv, nv + len(lp))
            verts.append(ring)
            nv += len(lp)
            a, b = prev, np.roll(prev, -1)
            a2, b2 = idx, np.roll(idx, -1)
            # Boundary edges run a -> b in the faces: the new strip uses b -> a, and its own
            # free edges a2 -> b2 keep the orientation.
            faces.append(np.stack([b, a, a2], axis=1))
            faces.append(np.stack([b, a2, b2], axis=1))
            prev = idx
    return TriMesh(np.vstack(verts), np.vstack(faces))


def cap_veins(mesh):
    """Every cut vein closed flat by a fan from its loop's centroid (mitral and holes left)."""
    from laa_core.io.mesh import TriMesh

    verts, faces = [mesh.verts], [mesh.faces]
    nv = mesh.n_verts
    for lp, _ in _vein_loops(mesh):
        verts.append(mesh.verts[lp].mean(axis=0)[None])
        faces.append(np.stack([np.roll(lp, -1), lp, np.full(len(lp), nv)], axis=1))
        nv += 1
    return TriMesh(np.vstack(verts), np.vstack(faces))


def amputate(mesh, origin, normal, height, rings=4):
    """The atrium with its appendage cut off exactly along the section contour of the plane
    (origin, normal) that contains the origin, the opening closed by a cap of ``rings`` rings
    bulging ``height`` mm along ``normal`` at its centre (negative: a dimple). None when the
    plane does not separate the appendage cleanly."""
    from laa_core.io.mesh import MeshError, TriMesh
    from laa_core.surface.clip import ClipError, _clip_scalar, _pick_loop
    from laa_core.surface.plane import Plane, closed_section_loops_faces
    from laa_core.surface.topology import boundary_loops, edge_face_components, largest_component

    pl = Plane(origin, normal)
    d = pl.signed_distance(mesh.verts)
    d = np.where(np.abs(d) < 1e-9, 1e-9, d)
    loops = closed_section_loops_faces(mesh, pl)
    if not loops:
        return None
    _, band = _pick_loop(loops, pl)
    keep = np.ones(mesh.n_faces, bool)
    keep[band] = False
    n, labels = edge_face_components(mesh.faces, keep)
    bv = np.unique(mesh.faces[band])
    pos, neg = np.zeros(mesh.n_verts, bool), np.zeros(mesh.n_verts, bool)
    pos[bv[d[bv] > 0]] = True
    neg[bv[d[bv] <= 0]] = True
    laa = np.zeros(mesh.n_verts, bool)
    for k in range(n):
        v = np.unique(mesh.faces[labels == k])
        if pos[v].any() and neg[v].any():
            return None
        if pos[v].any():
            laa[v] = True
    inb = np.zeros(mesh.n_verts, bool)
    inb[bv] = True
    f = np.where(inb, -d, np.where(laa, -(np.abs(d) + 1e-6), np.abs(d) + 1e-6))
    try:
        body = largest_component(_clip_scalar(mesh, f))
        n0, new = len(boundary_loops(mesh)), boundary_loops(body)
    except (ClipError, MeshError):
        return None
    if len(new) != n0 + 1:
        return None
    b = new[int(np.argmin([np.abs(pl.signed_distance(body.verts[lp])).max() for lp in new]))]
    c = body.verts[b].mean(axis=0)
    verts, faces = [body.verts], [body.faces]
    nv, prev = body.n_verts, np.asarray(b)
    for j in range(1, rings):
        r = 1.0 - j / rings
        ring = c + r * (body.verts[b] - c) + height * (1.0 - r * r) * pl.normal
        idx = np.arange(nv, nv + len(b))
        verts.append(ring)
        nv += len(b)
        faces.append(np.stack([np.roll(prev, -1), prev, idx], axis=1))
        faces.append(np.stack([np.roll(prev, -1), idx, np.roll(idx, -1)], axis=1))
        prev = idx
    verts.append((c + height * pl.normal)[None])
    faces.append(np.stack([np.roll(prev, -1), prev, np.full(len(b), nv)], axis=1))
    return TriMesh(np.vstack(verts), np.vstack(faces))


def _ref(w, o, n):
    return dict(zip(("origin", "normal"), w.plane(o, n)))


def cases():
    """(name, mesh, ref dict with origin/normal or None, has_laa)."""
    for name, mesh, ref in H2.bases():
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        c = mesh.verts.mean(axis=0)
        span = float(np.ptp(mesh.verts, axis=0).max())

        rng = _rng(name + "twist")
        h = float(rng.uniform(0.8, 0.95))
        w = H2.Warp().add(twist(c, span, rng)).add(H2.rigid(rng))
        yield f"{name}~twist_fine{h:.2f}", apply(fine_remesh(mesh, h), w), _ref(w, o, n), True

        rng = _rng(name + "taper")
        m = linear_subdivision(mesh)
        m = B._punch_hole(m, H3._vertex_at(m, o, n, -1.5, 1.5, rng), float(rng.uniform(2.0, 3.0)))
        w = H2.Warp().add(taper(c, span, rng)).add(H2.rigid(rng))
        yield f"{name}~taper_subdiv_neckring", apply(m, w), _ref(w, o, n), True

        rng = _rng(name + "sine")
        m = extend_veins(mesh, rng)
        w = H2.Warp().add(sine(rng)).add(mirror(c, rng)).add(H2.rigid(rng))
        yield f"{name}~sine_mirror_veinext", apply(m, w), _ref(w, o, n), True

        rng = _rng(name + "veincap")
        m = hc_laplacian(cap_veins(mesh))
        w = H2.Warp().add(H2.rigid(rng))
        yield f"{name}~veincap_hc", apply(m, w), _ref(w, o, n), True

    # Atria without an appendage, from every base: cut along the reader's plane moved by
    # -3..+4 mm, capped by a dome or a dimple, warped and re-meshed.
    for k, (name, mesh, ref) in enumerate(H2.bases()):
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        rng = _rng(name + "nolaa")
        off, hgt = float(rng.uniform(-3.0, 4.0)), float(rng.uniform(-3.0, 3.0))
        body = None
        for shift in (off, off + 1.0, off - 1.0, 0.0, 2.0, -2.0, 4.0):  # the first that separates cleanly
            body = amputate(mesh, o + shift * n, n, hgt)
            if body is not None:
                break
        if body is None:  # kit_ssm_la_03: no plane near the reader's separates the appendage alone
            continue
        c = body.verts.mean(axis=0)
        span = float(np.ptp(body.verts, axis=0).max())
        warp = (twist(c, span, rng), taper(c, span, rng), sine(rng))[k % 3]
        body = (fine_remesh(body, float(rng.uniform(0.8, 0.95))), linear_subdivision(body),
                hc_laplacian(body))[(k // 3) % 3]
        w = H2.Warp().add(warp).add(H2.rigid(rng))
        yield f"{name}~cut{shift:+.0f}_cap{hgt:+.0f}-no_laa", apply(body, w), None, False

    from laa_core.segmentation.phantoms import FAMILIES, make_phantom
    from laa_core.surface import mask_to_mesh

    for k in range(10):
        fam = FAMILIES[k % len(FAMILIES)]
        mesh, o, n = H3.phantom_with_truth(600 + k, fam)
        rng = _rng(f"phantom{600 + k}")
        c, span = mesh.verts.mean(axis=0), float(np.ptp(mesh.verts, axis=0).max())
        w = H2.Warp().add(twist(c, span, rng) if k % 2 == 0 else sine(rng)).add(H2.rigid(rng))
        m = fine_remesh(mesh, float(rng.uniform(0.8, 0.95))) if k % 2 == 0 else linear_subdivision(mesh)
        yield f"phantom_{600 + k}_{fam}~{'twist_fine' if k % 2 == 0 else 'sine_subdiv'}", apply(m, w), _ref(w, o, n), True
    for k in range(4):
        fam = FAMILIES[k % len(FAMILIES)]
        _, label, _ = make_phantom(610 + k, spacing=1.5, source="synthetic", family=fam)
        mesh = mask_to_mesh(label, labels=(1,))
        rng = _rng(f"phantom{610 + k}nolaa")
        c, span = mesh.verts.mean(axis=0), float(np.ptp(mesh.verts, axis=0).max())
        w = H2.Warp().add(taper(c, span, rng) if k % 2 == 0 else twist(c, span, rng)).add(H2.rigid(rng))
        yield f"phantom_{610 + k}~body_only-no_laa", apply(mesh, w), None, False


def tolerant_reference(key: str):
    """The stored-plane lookup of frozen set ``key`` for :func:`bench_ostium_heldout3.frozen_main`
    when a remesher is not bit-reproducible (pymeshlab's re-meshing: kit_ssm_la_02's 0.8 mm
    copy came out with another triangle count on a second run): the mesh size is checked to
    3 %, the planes (which come from the warps, not the meshes) exactly."""
    def reference(data, nm, m, r):
        fz = next(c for c in data[key]["cases"] if c["case"] == nm)
        assert abs(fz["n_faces"] - m.n_faces) <= 0.03 * fz["n_faces"], (nm, fz["n_faces"], m.n_faces)
        return H2.frozen_reference(data, key, nm, m, r, check_faces=False)
    return reference


_reference = tolerant_reference("heldout4")


def main():
    H3.frozen_main("heldout4", "Frozen held-out set 4 (benchmarks/bench_ostium_heldout4.py, issue 12 session 7): the "
                   "reader planes of the base atria (and the phantoms' true ostia) carried through each variant's "
                   "warp (origin f(o), normal J^-T n); written before the method was run on these variants.",
                   cases, "Ostium benchmark, frozen held-out set 4 (bench_ostium_heldout4.py)", reference=_reference)


if __name__ == "__main__":
    main()
