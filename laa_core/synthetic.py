"""Synthetic left atrial appendages of the four clinical morphology families.

For demos and tests: seeded, reproducible, a few tenths of a second per shape.

Construction (in a local frame: the ostium in the plane z = 0, the appendage
in z > 0, +x "superior"):

1. each family is a set of lobes, a lobe being a centreline (points, mm) with
   a radius per point; the trunk starts below the ostium plane (z = -4 mm);
2. the implicit shape is the smooth union of swept spheres along the lobes
   (radius varying linearly along each centreline segment), plus a weak
   random ripple, flattened in y to make the ostium oval;
3. flying-edges iso-surface (VTK) on a 0.7 mm grid, clipped by the plane
   z = 0, kept component on the appendage side: an open surface whose only
   boundary loop is the ostium;
4. isotropic re-meshing (pymeshlab) to the wanted vertex count, outward
   normals;
5. a random rigid motion (rotation uniformly random, translation up to 60 mm).

Families (see docs in ``shared/design/CLINICAL.md``):

- ``chicken_wing``: a tube with a sharp bend (90-140 degrees) of the dominant
  lobe in its proximal/middle part, the distal part folding back;
- ``windsock``: one long dominant lobe, little bend, tapering to its tip;
- ``cactus``: a dominant central trunk with two thick secondary lobes, one
  extending superiorly and one inferiorly;
- ``cauliflower``: short and wide, 4-7 small lobes, no dominant lobe.

Mesh ``meta`` holds ``family``, ``seed``, the rigid motion (``rotation``
(3, 3), ``translation`` (3,): world = R @ local + t), the ostium plane in
world coordinates (``ostium_origin``, ``ostium_normal`` pointing into the
appendage) and ``params`` (the drawn shape parameters, mm).
"""
from __future__ import annotations

import numpy as np

from laa_core.io.mesh import MeshError, TriMesh

FAMILIES = ("chicken_wing", "windsock", "cactus", "cauliflower")

#: default range of vertex counts
N_VERTS_RANGE = (1500, 6000)
_GRID_MM = 0.7


class SyntheticError(MeshError):
    """Bad arguments to the synthetic generator."""


# ----------------------------------------------------------------------------- centrelines
def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians around unit ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _path(start, direction, pieces, step=1.0) -> np.ndarray:
    """Centreline points (m, 3) from ``start`` along ``direction``.

    ``pieces``: list of ``(length_mm, bend_rad, axis)``: each piece runs
    ``length_mm`` while the direction turns by ``bend_rad`` around ``axis``
    (uniformly along the piece: an arc, or straight when ``bend_rad`` is 0).
    """
    p = np.asarray(start, float)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    pts = [p.copy()]
    for length, bend, axis in pieces:
        n = max(int(np.ceil(length / step)), 1)
        r = _rot(axis, bend / n) if bend else np.eye(3)
        for _ in range(n):
            d = r @ d
            p = p + d * (length / n)
            pts.append(p.copy())
    return np.asarray(pts)


def _arclength_fraction(pts: np.ndarray) -> np.ndarray:
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    return s / s[-1]


def _perp(d: np.ndarray, rng) -> np.ndarray:
    """A random unit vector perpendicular to ``d``."""
    v = np.cross(d, rng.normal(size=3))
    return v / np.linalg.norm(v)


# ----------------------------------------------------------------------------- families
# Each returns (lobes, params): lobes is a list of (points (m,3), radii (m,)) in mm.
def _trunk_start(r0):
    """The trunk's first piece starts 4 mm below the ostium plane, along +z."""
    return np.array([0.0, 0.0, -4.0]), np.array([0.0, 0.0, 1.0])


def _chicken_wing(rng):
    r0 = rng.uniform(9.0, 12.0)
    l1 = rng.uniform(14.0, 24.0)           # proximal part, before the bend
    bend = np.deg2rad(rng.uniform(100.0, 165.0))
    arc = rng.uniform(5.0, 9.0)            # a sharp bend: short arc
    l2 = rng.uniform(16.0, 28.0)           # distal part
    final = np.deg2rad(rng.uniform(95.0, 130.0))   # direction of the wing tip, from +z
    back = max(bend - final, 0.0)          # the folded part curves back towards horizontal
    tilt = np.deg2rad(rng.uniform(-12.0, 12.0))
    axis = np.array([0.0, 1.0, 0.0])
    start, d = _trunk_start(r0)
    d = _rot([1, 0, 0], tilt) @ d
    for _ in range(20):                     # keep the folded tip above the ostium plane
        twist = axis + rng.normal(0, 0.15, 3)
        pts = _path(start, d, [(4.0 + l1, 0.0, axis), (arc, bend, axis),
                               (0.4 * l2, -0.7 * back, twist), (0.6 * l2, -0.3 * back, twist)])
        s = _arclength_fraction(pts)
        rad = r0 * np.interp(s, [0, 0.3, 0.55, 1.0], [1.0, 0.82, 0.62, 0.38])
        rad = np.maximum(rad, 2.8)
        seg2 = s > 0.5
        above = np.all(pts[seg2, 2] - rad[seg2] > 3.0)
        lateral = np.linalg.norm(pts[:, :2], axis=1).max()   # the wing must stick out sideways
        if above and lateral > 2.2 * r0:
            break
        if not above:
            l2 = max(0.92 * l2, 14.0)
        else:
            l2 = min(1.1 * l2, 34.0)
        bend = max(bend - np.deg2rad(4.0), np.deg2rad(95.0))
    params = dict(ostium_radius=r0, proximal_length=l1, bend_deg=float(np.rad2deg(bend)),
                  bend_arc=arc, distal_length=l2)
    return [(pts, rad)], params


def _windsock(rng):
    r0 = rng.uniform(9.0, 12.5)
    length = rng.uniform(28.0, 44.0)
    bend = np.deg2rad(rng.uniform(5.0, 30.0))
    tip = rng.uniform(0.3, 0.45)
    bulge = rng.uniform(0.0, 0.15)
    start, d = _trunk_start(r0)
    axis = _perp(d, rng)
    pts = _path(start, d, [(4.0 + 0.4 * length, 0.3 * bend, axis), (0.6 * length, 0.7 * bend, axis)])
    s = _arclength_fraction(pts)
    rad = r0 * (1.0 + bulge * np.sin(np.pi * np.clip(s * 1.6, 0, 1))) * (1.0 - (1.0 - tip) * s ** 1.6)
    params = dict(ostium_radius=r0, length=length, bend_deg=float(np.rad2deg(bend)), tip_ratio=tip)
    return [(pts, np.maximum(rad, 2.8))], params


def _cactus(rng):
    # A dominant trunk with two arms, one superior and one inferior, long and thick enough to
    # read as lobes rather than vein-like twigs: the clinical "cactus".
    r0 = rng.uniform(9.0, 12.0)
    length = rng.uniform(22.0, 30.0)
    start, d = _trunk_start(r0)
    axis = _perp(d, rng)
    trunk = _path(start, d, [(4.0 + length, np.deg2rad(rng.uniform(0, 15)), axis)])
    s = _arclength_fraction(trunk)
    trad = r0 * (1.0 - 0.4 * s ** 1.3)
    lobes = [(trunk, trad)]
    where = [rng.uniform(0.42, 0.6), rng.uniform(0.5, 0.72)]   # along the trunk (arc-length fraction)
    sides = [1.0, -1.0]                                         # superior, inferior
    side_params = []
    for k in range(len(where)):
        i = int(np.argmin(np.abs(s - where[k])))
        base, tdir = trunk[i], trunk[min(i + 1, len(trunk) - 1)] - trunk[max(i - 1, 0)]
        tdir /= np.linalg.norm(tdir)
        sup = np.array([sides[k], 0.0, 0.0])
        sup = sup - tdir * (sup @ tdir)
        sup = _rot(tdir, np.deg2rad(rng.uniform(-20, 20))) @ (sup / np.linalg.norm(sup))
        ang = np.deg2rad(rng.uniform(60.0, 80.0))     # from the trunk axis
        ldir = np.cos(ang) * tdir + np.sin(ang) * sup
        llen = rng.uniform(15.0, 20.0)
        lr = max(trad[i] * rng.uniform(0.65, 0.8), 3.2)
        curl = np.cross(ldir, tdir)
        lp = _path(base, ldir, [(trad[i] * 0.5, 0.0, curl), (llen, np.deg2rad(rng.uniform(0, 25)), curl)])
        ls = _arclength_fraction(lp)
        lobes.append((lp, np.maximum(lr * (1.0 - 0.25 * ls), 2.8)))
        side_params.append(dict(at=float(where[k]), side=float(sides[k]), length=llen, radius=lr))
    params = dict(ostium_radius=r0, length=length, side_lobes=side_params)
    return lobes, params


def _cauliflower(rng):
    r0 = rng.uniform(9.5, 12.0)
    depth = rng.uniform(14.0, 22.0)
    width = r0 * rng.uniform(1.15, 1.4)
    start, d = _trunk_start(r0)
    body_c = np.array([0.0, 0.0, max(0.45 * depth, 0.6 * width)])   # the body stays above the ostium
    neck = _path(start, d, [(4.0 + 0.45 * depth, 0.0, [1, 0, 0])])
    lobes = [(neck, np.full(len(neck), r0))]
    # the body: a short wide blob, made of a few overlapping spheres
    for k in range(3):
        off = rng.normal(0, 0.18 * width, 3) * [1, 1, 0.5]
        c = body_c + off
        lobes.append((np.array([c, c + [0, 0, 0.01]]), np.full(2, width * rng.uniform(0.8, 1.0))))
    n_lobes = int(rng.integers(4, 8))
    phis = (np.arange(n_lobes) / n_lobes + rng.uniform(0, 1)) * 2 * np.pi + rng.normal(0, 0.3, n_lobes)
    lobe_params = []
    for phi in phis:
        theta = np.deg2rad(rng.uniform(25.0, 90.0))  # from +z
        u = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
        lr = rng.uniform(4.5, 7.0)
        llen = rng.uniform(1.5, 5.0)
        base = body_c + u * width * 0.55
        lp = _path(base, u, [(width * 0.35 + llen, np.deg2rad(rng.uniform(-20, 20)), _perp(u, rng))])
        if np.min(lp[:, 2]) - lr < 3.0:                # keep the lobes above the ostium plane
            lp[:, 2] = np.maximum(lp[:, 2], lr + 3.0)
        ls = _arclength_fraction(lp)
        lobes.append((lp, lr * (1.0 - 0.25 * ls)))
        lobe_params.append(dict(theta_deg=float(np.rad2deg(theta)), radius=lr, length=llen))
    # short overall: the top of the lobes at most ~1.2 ostium diameters above the ostium
    top = max(float(np.max(p[:, 2] + r)) for p, r in lobes)
    limit = 2.1 * r0 * rng.uniform(0.95, 1.05)
    if top > limit:
        for p, r in lobes:
            p[:, 2] = np.where(p[:, 2] > 0, p[:, 2] * (limit - r.mean()) / (top - r.mean()), p[:, 2])
    params = dict(ostium_radius=r0, depth=depth, width=width, lobes=lobe_params)
    return lobes, params


_BUILDERS = {"chicken_wing": _chicken_wing, "windsock": _windsock, "cactus": _cactus,
             "cauliflower": _cauliflower}


# ----------------------------------------------------------------------------- implicit shape
def _lobe_field(axes, pts: np.ndarray, rad: np.ndarray, flatten: float, margin: float) -> np.ndarray:
    """Distance-like field of swept spheres along a centreline on a grid; < 0 inside, mm.

    ``axes``: the grid's (xs, ys, zs) coordinates; returns (nz, ny, nx). The
    shape is built round and squeezed by ``flatten`` in y. Only grid points
    within ``margin`` mm of a segment's bounding box are computed; the others
    get ``margin``.
    """
    xs, ys, zs = axes
    out = np.full((len(zs), len(ys), len(xs)), float(margin))
    h = xs[1] - xs[0]
    for a, b, ra, rb in zip(pts[:-1], pts[1:], rad[:-1], rad[1:]):
        lo = np.minimum(a, b) - max(ra, rb) - margin
        hi = np.maximum(a, b) + max(ra, rb) + margin
        lo[1], hi[1] = lo[1] * flatten, hi[1] * flatten
        sl = []
        for ax, lo_k, hi_k in zip((xs, ys, zs), lo, hi):
            i0 = max(int(np.floor((lo_k - ax[0]) / h)), 0)
            i1 = min(int(np.ceil((hi_k - ax[0]) / h)) + 1, len(ax))
            sl.append(slice(i0, max(i1, i0)))
        X, Y, Z = np.meshgrid(xs[sl[0]], ys[sl[1]] / flatten, zs[sl[2]], indexing="ij")
        q = np.stack([X, Y, Z], axis=-1).transpose(2, 1, 0, 3)   # (z, y, x, 3)
        ab = b - a
        t = np.clip((q - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
        d = np.linalg.norm(q - (a + t[..., None] * ab), axis=-1) - (ra + t * (rb - ra))
        block = out[sl[2], sl[1], sl[0]]
        np.minimum(block, d, out=block)
    return out


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (smooth union) with blending width ``k`` mm."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _surface(lobes, flatten: float, ripple, grid=_GRID_MM) -> TriMesh:
    """Iso-surface of the smooth union of the lobes, clipped at z = 0 (open at the ostium)."""
    import pyvista as pv

    allp = np.vstack([p for p, _ in lobes])
    allr = np.concatenate([r for _, r in lobes])
    lo = (allp - allr[:, None]).min(axis=0) - 2.0
    hi = (allp + allr[:, None]).max(axis=0) + 2.0
    lo[2] = -2.0 * grid
    lo[1] *= flatten
    hi[1] *= flatten
    dims = np.ceil((hi - lo) / grid).astype(int) + 1
    axes = [lo[k] + grid * np.arange(dims[k]) for k in range(3)]
    blend = 2.5                                 # smooth-union width between lobes, mm
    field = None
    for pts, rad in lobes:
        f = _lobe_field(axes, pts, rad, flatten, margin=blend + 2.0)
        field = f if field is None else _smin(field, f, blend)
    Z, Y, X = np.meshgrid(axes[2], axes[1] / flatten, axes[0], indexing="ij")
    q = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)   # x fastest: VTK point order
    amp, waves, phases = ripple
    field = field.reshape(-1) + amp * np.sin(q @ waves.T + phases).mean(axis=1)
    field = np.maximum(field, -q[:, 2] - grid)  # closed a little below the ostium plane
    img = pv.ImageData(dimensions=dims, spacing=(grid,) * 3, origin=lo)
    img.point_data["f"] = field
    iso = img.contour([0.0], scalars="f", method="flying_edges")
    iso = iso.clip(normal=(0, 0, 1), origin=(0, 0, 0), invert=False)  # keep z >= 0
    iso = pv.PolyData(iso) if not isinstance(iso, pv.PolyData) else iso
    iso = iso.triangulate().clean()
    return TriMesh.from_pyvista(iso)


# ----------------------------------------------------------------------------- public API
def _rigid(rng) -> tuple[np.ndarray, np.ndarray]:
    """A uniformly random rotation (3, 3) and a translation (3,) in mm."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return r, rng.uniform(-60.0, 60.0, 3)


def make_laa(family: str, seed: int, n_verts: int | None = None, rigid: bool = True) -> TriMesh:
    """One synthetic LAA of ``family`` (one of :data:`FAMILIES`), open at its ostium.

    ``seed`` makes it reproducible. ``n_verts``: the vertex count to aim at
    (within a few %; default a random count in 1,500-6,000). ``rigid``: apply
    a random rotation and translation (else the ostium lies in z = 0 centred
    near the origin with the appendage in +z). Returns a :class:`TriMesh` in mm
    with one boundary loop (the ostium), outward normals, and ``meta`` as
    described in the module docstring.
    """
    from laa_core.io.mesh_check import boundary_loops, largest_component, orient_outward, resample_mesh

    if family not in _BUILDERS:
        raise SyntheticError(f"unknown LAA family {family!r}; use one of {', '.join(FAMILIES)}")
    if n_verts is not None and not (100 <= int(n_verts) <= 200_000):
        raise SyntheticError(f"n_verts must be between 100 and 200000, got {n_verts}")
    rng = np.random.default_rng([int(seed), FAMILIES.index(family)])
    lobes, params = _BUILDERS[family](rng)
    flatten = rng.uniform(0.7, 0.92)           # ostium oval: dmin/dmax
    ripple = (rng.uniform(0.25, 0.5), rng.normal(0, 0.5, (6, 3)), rng.uniform(0, 2 * np.pi, 6))
    lo, hi = N_VERTS_RANGE                     # drawn a little inside: re-meshing hits it within ~3 %
    target = int(n_verts) if n_verts is not None else int(rng.integers(int(lo * 1.035), int(hi * 0.965)))
    rot, trans = _rigid(rng)

    mesh = largest_component(_surface(lobes, flatten, ripple))
    mesh = orient_outward(resample_mesh(mesh, target))
    loops = boundary_loops(mesh)
    if len(loops) != 1:
        raise MeshError(f"internal error: synthetic {family} (seed {seed}) has {len(loops)} boundary loops")
    mesh.verts[loops[0], 2] = 0.0               # re-meshing may lift the ostium by ~1e-3 mm
    mesh.verts[:, 2] = np.maximum(mesh.verts[:, 2], 0.0)
    origin = mesh.verts[loops[0]].mean(axis=0)
    params.update(flatten=float(flatten), n_verts_target=target)
    meta = dict(family=family, seed=int(seed), params=params)
    if rigid:
        mesh = TriMesh(mesh.verts @ rot.T + trans, mesh.faces)
        origin = rot @ origin + trans
        normal = rot @ np.array([0.0, 0.0, 1.0])
    else:
        rot, trans, normal = np.eye(3), np.zeros(3), np.array([0.0, 0.0, 1.0])
    meta.update(rotation=rot, translation=trans, ostium_origin=origin, ostium_normal=normal)
    mesh.meta = meta
    return mesh


def make_cohort(n_per_family: int, seed: int = 0, **kw) -> list[tuple[str, str, TriMesh]]:
    """``n_per_family`` shapes of each family: a list of ``(id, family, mesh)``.

    IDs are ``"<family>_<k>"`` (k from 1), ordered family by family. ``seed``
    sets the whole cohort; extra keywords go to :func:`make_laa`.
    """
    if int(n_per_family) < 1:
        raise SyntheticError(f"n_per_family must be at least 1, got {n_per_family}")
    out = []
    for fam in FAMILIES:
        for k in range(int(n_per_family)):
            out.append((f"{fam}_{k + 1:02d}", fam, make_laa(fam, seed=int(seed) * 100003 + k, **kw)))
    return out
