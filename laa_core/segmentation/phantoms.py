"""Synthetic contrast-CT phantoms of the left atrium (LA) with its appendage (LAA).

No public network weights may be used by this project, so the segmentation
network is trained on phantoms that the project generates itself. A phantom
is a small thorax around a left atrium: the LA blood pool (label 1), the
appendage (label 2) and competing bright or dark structures that are *not*
labelled: left ventricle, aorta and pulmonary artery (contrast-filled),
pulmonary veins beyond their ostia, right atrium and ventricle (variable
contrast), myocardium (50-150 HU), pericardial fat (about -100 HU), lung
(about -850 HU), spine, ribs and sternum (bone), plus partial volume, blur
(point-spread function), noise and contrast variation.

The scene is built in a canonical frame in millimetres whose axes follow the
patient (LPS: +x patient left, +y posterior, +z superior) with the LA centre
at the origin; it is then rotated a little, deformed smoothly and sampled on
the output grid. Atrial shapes come from

* ``"synthetic"``: a perturbed ellipsoid with pulmonary-vein stubs and an
  appendage of one of the project's four families (chicken wing, windsock,
  cactus, cauliflower: the lobes of ``laa_core.synthetic``'s builders, or tubes
  built here when that module is absent; appendage truth known), or
* ``"mesh"``: the real and shape-model atria of ``../shared/data/la_meshes``
  when that folder is present (voxelised, scaled, rotated, deformed). Their
  appendage is not separated from the body, so these phantoms carry label 1
  for the whole atrium and ``meta["laa_labelled"] = False``.

``make_phantom`` works without the shared data (synthetic bodies only), so
training is reproducible on a fresh clone.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import SimpleITK as sitk
from scipy import ndimage

from laa_core import env, synthetic
from laa_core.io.mesh import TriMesh

#: Label values of the segmentation.
BACKGROUND, BODY, APPENDAGE = 0, 1, 2
FAMILIES = synthetic.FAMILIES
_ROOT = Path(__file__).resolve().parents[2]
MESH_FILES = ("kit_la_mri.vtp",) + tuple(f"kit_ssm_la_{i:02d}.vtk" for i in range(1, 8))


class PhantomError(ValueError):
    """Bad arguments for a phantom (a message the user can act on)."""


def default_atria_dir() -> Path | None:
    """The shared ``la_meshes`` folder if present (env ``LAA_SHARED_DATA`` or ``../shared/data``)."""
    base = Path(env.get(env.SHARED_DATA, _ROOT.parent / "shared" / "data"))
    d = base / "la_meshes"
    return d if d.is_dir() else None


# ---------------------------------------------------------------- signed distances (mm)

def sd_ellipsoid(q: np.ndarray, radii) -> np.ndarray:
    """Approximate signed distance (mm) of points ``q`` (..., 3) to an axis-aligned ellipsoid at 0."""
    r = np.asarray(radii, float)
    k0 = np.linalg.norm(q / r, axis=-1)
    k1 = np.linalg.norm(q / (r * r), axis=-1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)


def sd_tube(q: np.ndarray, pts: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Signed distance (mm) to a tube along polyline ``pts`` (m, 3) with radius ``radii`` (m,) mm.

    Rounded ends; the radius varies linearly along each segment.
    """
    out = np.full(q.shape[:-1], 1e4, dtype=np.float32)
    for a, b, ra, rb in zip(pts[:-1], pts[1:], radii[:-1], radii[1:]):
        ab = b - a
        L2 = float(ab @ ab) + 1e-9
        lo, hi = np.minimum(a, b) - max(ra, rb) - 4.0, np.maximum(a, b) + max(ra, rb) + 4.0
        # only evaluate inside the segment's box (speed); elsewhere keep the running min
        box = np.all((q >= lo) & (q <= hi), axis=-1)
        if not box.any():
            continue
        qb = q[box]
        t = np.clip(((qb - a) @ ab) / L2, 0.0, 1.0)
        d = np.linalg.norm(qb - (a + t[:, None] * ab), axis=-1) - (ra + t * (rb - ra))
        out[box] = np.minimum(out[box], d)
    return out


def smin(a: np.ndarray, b: np.ndarray, k: float = 3.0) -> np.ndarray:
    """Smooth minimum (union) of two signed distances with blending width ``k`` mm."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _occ(sd: np.ndarray, width: float) -> np.ndarray:
    """Partial-volume occupancy in [0, 1] of the inside of ``sd`` over a ramp ``width`` mm."""
    return np.clip(0.5 - sd / width, 0.0, 1.0).astype(np.float32)


def _waves(rng, n, amp, wavelength):
    """A random smooth scalar field: sum of ``n`` plane waves, returns f(q) -> (...)."""
    k = rng.normal(size=(n, 3))
    k = k / np.linalg.norm(k, axis=1, keepdims=True) * (2 * np.pi / rng.uniform(*wavelength, size=(n, 1)))
    ph = rng.uniform(0, 2 * np.pi, n)
    a = rng.uniform(0.5, 1.0, n) * amp / np.sqrt(n)

    def f(q):
        return (np.sin(q @ k.T + ph) * a).sum(-1).astype(np.float32)
    return f


def _rotation(rng, max_deg):
    """A random rotation matrix with angle at most ``max_deg`` degrees."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.deg2rad(rng.uniform(-max_deg, max_deg))
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


# ---------------------------------------------------------------- appendage centrelines

def _laa_tubes(rng, family: str, start: np.ndarray, d0: np.ndarray, r0: float):
    """Centreline tubes of an appendage of ``family``: list of (pts (m,3), radii (m,)) in mm."""
    # a perpendicular frame around the initial direction
    e1 = _unit(np.cross(d0, [0.0, 0.0, 1.0]) if abs(d0[2]) < 0.9 else np.cross(d0, [1.0, 0, 0]))
    e2 = np.cross(d0, e1)

    def curve(p0, d, length, r_start, r_end, bend_deg=0.0, bend_at=0.5, n=12):
        phi = rng.uniform(0, 2 * np.pi)
        bend_axis = np.cos(phi) * e1 + np.sin(phi) * e2    # direction the curve bends towards
        pts, p, dirn = [p0], p0.copy(), d.copy()
        step = length / n
        for i in range(1, n + 1):
            if i / n > bend_at and bend_deg:
                turn = np.deg2rad(bend_deg) / max(1, int(n * (1 - bend_at)))
                dirn = _unit(np.cos(turn) * dirn + np.sin(turn) * bend_axis)
                bend_axis = _unit(bend_axis - (bend_axis @ dirn) * dirn) if abs(bend_axis @ dirn) < 0.99 else bend_axis
            dirn = _unit(dirn + 0.08 * rng.normal(size=3))
            p = p + step * dirn
            pts.append(p.copy())
        t = np.linspace(0, 1, n + 1)
        return np.array(pts), r_start + (r_end - r_start) * t ** 1.3

    tubes = []
    if family == "windsock":
        tubes.append(curve(start, d0, rng.uniform(28, 42), r0, rng.uniform(3.5, 5.5), rng.uniform(0, 35)))
    elif family == "chicken_wing":
        tubes.append(curve(start, d0, rng.uniform(32, 45), r0, rng.uniform(3.5, 5.0),
                           rng.uniform(100, 160), rng.uniform(0.3, 0.55)))
    elif family == "cactus":
        main = curve(start, d0, rng.uniform(25, 35), r0, rng.uniform(4.0, 5.5), rng.uniform(0, 25))
        tubes.append(main)
        for sgn in (1, -1):
            k = rng.integers(4, 8)
            side = _unit(sgn * e2 + 0.4 * d0 + 0.2 * rng.normal(size=3))
            tubes.append(curve(main[0][k], side, rng.uniform(12, 20), 0.55 * main[1][k], 3.0, 0.0))
    elif family == "cauliflower":
        main = curve(start, d0, rng.uniform(14, 20), r0, 0.8 * r0, 0.0, n=6)
        tubes.append(main)
        for _ in range(rng.integers(3, 6)):
            k = rng.integers(3, 7)
            side = _unit(d0 + 0.9 * rng.normal(size=3))
            tubes.append(curve(main[0][k], side, rng.uniform(6, 12), rng.uniform(4, 6.5), rng.uniform(3, 5), 0.0, n=4))
    else:
        raise PhantomError(f"unknown appendage family {family!r}; use one of {FAMILIES}")
    return tubes


def _project_laa_lobes(family: str, seed: int, ostium: np.ndarray, d0: np.ndarray, roll: float):
    """The lobes of ``laa_core.synthetic``'s family builders, placed at ``ostium`` along ``d0``.

    The builders work in a local frame (ostium in z = 0, appendage in +z, +x superior);
    here local z -> ``d0`` and local x -> the superior direction perpendicular to ``d0``
    rolled by ``roll`` radians. Returns a list of (points (m,3), radii (m,)) in the
    scene frame, or None for a family that ``laa_core.synthetic`` does not build.
    """
    if family not in synthetic.FAMILIES:
        return None
    builder = synthetic._BUILDERS[family]
    fam_index = synthetic.FAMILIES.index(family)
    lrng = np.random.default_rng([int(seed), fam_index, 17])
    lobes, _params = builder(lrng)
    sup = np.array([0.0, 0.0, 1.0]) - d0[2] * d0
    sup = _unit(sup) if np.linalg.norm(sup) > 1e-6 else _unit(np.cross(d0, [1.0, 0, 0]))
    side = np.cross(d0, sup)
    ex = np.cos(roll) * sup + np.sin(roll) * side
    ey = np.cross(d0, ex)
    M = np.stack([ex, ey, d0], axis=1)          # columns: local x, y, z in the scene
    return [(ostium + np.asarray(p, float) @ M.T, np.asarray(r, float)) for p, r in lobes]


# ---------------------------------------------------------------- mesh atria

@functools.lru_cache(maxsize=16)
def _mesh_atrium_sdf(path: str):
    """Voxelise an atrium mesh at 1 mm: (sdf (z,y,x) float32 mm, origin xyz, landmarks dict).

    Open meshes (shape-model atria with open veins and mitral valve) are capped first.
    The landmarks are ``mv`` (mitral valve centre) and ``pvs`` (list of vein ostia), in mm.
    """
    import pyvista as pv
    from vtkmodules.vtkFiltersModeling import vtkFillHolesFilter  # noqa: F401 (pyvista uses it)
    from vtkmodules.vtkImagingStencil import vtkImageStencilToImage, vtkPolyDataToImageStencil

    mesh = pv.read(path).extract_surface(algorithm=None).triangulate().clean()
    loops = []
    edges = mesh.extract_feature_edges(boundary_edges=True, feature_edges=False,
                                       manifold_edges=False, non_manifold_edges=False)
    if edges.n_points:
        edges = edges.connectivity()
        ids = np.asarray(edges.point_data["RegionId"])
        for r in np.unique(ids):
            p = np.asarray(edges.points)[ids == r]
            if len(p) >= 8:
                loops.append((len(p), p.mean(0)))
        mesh = mesh.fill_holes(1e4).clean()
    lo = np.floor(np.asarray(mesh.bounds)[0::2]) - 3
    hi = np.ceil(np.asarray(mesh.bounds)[1::2]) + 3
    dims = (hi - lo).astype(int) + 1
    img = pv.ImageData(dimensions=dims, spacing=(1, 1, 1), origin=lo)
    st = vtkPolyDataToImageStencil()
    st.SetInputData(mesh)
    st.SetOutputOrigin(*lo)
    st.SetOutputSpacing(1, 1, 1)
    st.SetOutputWholeExtent(img.GetExtent())
    st.Update()
    conv = vtkImageStencilToImage()
    conv.SetInputConnection(st.GetOutputPort())
    conv.SetInsideValue(1)
    conv.SetOutsideValue(0)
    conv.Update()
    inside = np.asarray(pv.wrap(conv.GetOutput()).point_data.active_scalars).reshape(dims[::-1]).astype(bool)
    inside = ndimage.binary_fill_holes(inside)
    lab, n = ndimage.label(inside)
    if n > 1:
        inside = lab == (np.argmax(np.bincount(lab.ravel())[1:]) + 1)
    sdf = (ndimage.distance_transform_edt(~inside) - ndimage.distance_transform_edt(inside)).astype(np.float32)
    name = Path(path).name
    lm = {}
    csv = Path(path).with_name(Path(path).stem + "_orifices.csv")
    if csv.is_file():
        rows = [ln.split(",") for ln in csv.read_text().splitlines()[1:] if ln.strip()]
        pts = {r[0]: np.array([float(v) for v in r[1:4]]) for r in rows}
        lm["mv"] = pts.get("mitral valve")
        lm["pvs"] = [v for k, v in pts.items() if "vein" in k]
    elif loops:
        loops.sort(key=lambda t: -t[0])
        lm["mv"] = loops[0][1]
        lm["pvs"] = [c for _, c in loops[1:]]
    return sdf, lo, lm, name


# ---------------------------------------------------------------- the phantom

@dataclass
class PhantomSpec:
    """The random choices of one phantom (all lengths mm, intensities HU)."""

    seed: int
    source: str
    family: str | None
    contrast_hu: float
    meta: dict = field(default_factory=dict)


def _choose_source(rng, source, atria_dir):
    if source not in ("auto", "synthetic", "mesh"):
        raise PhantomError(f"source must be 'auto', 'synthetic' or 'mesh', not {source!r}")
    if source == "synthetic":
        return "synthetic", None
    files = [atria_dir / f for f in MESH_FILES] if atria_dir is not None else []
    files = [f for f in files if f.is_file()]
    if source == "mesh" and not files:
        raise PhantomError("source='mesh' needs the shared atria folder (../shared/data/la_meshes); "
                           "set LAA_SHARED_DATA or use source='synthetic'")
    if source == "auto" and (not files or rng.random() < 0.6):
        return "synthetic", None
    return "mesh", files[int(rng.integers(len(files)))]


def make_phantom(seed: int, spacing=(1.0, 1.0, 1.0), shape=None, *, source: str = "auto",
                 family: str | None = None, contrast_hu: float | None = None,
                 offset_mm=(0.0, 0.0, 0.0), noise_hu: float | None = None,
                 atria_dir: str | Path | None = "default", with_mesh: bool = True,
                 origin=None):
    """A synthetic contrast CT of a left atrium with its labels.

    Parameters
    ----------
    seed : int, all random choices follow from it (same seed, same phantom).
    spacing : (sx, sy, sz) mm or a float; voxel size of the output grid.
    shape : (nx, ny, nz) voxels; default covers a 150 x 150 x 140 mm field of view.
    source : ``"auto"`` (synthetic or, when the shared atria are present, sometimes a
        real/shape-model atrium), ``"synthetic"`` or ``"mesh"``.
    family : appendage family of synthetic bodies (``FAMILIES``); random if None.
    contrast_hu : LA blood-pool brightness (HU); random 250-700 if None.
    offset_mm : (x, y, z) mm, where the LA centre lies relative to the grid centre
        (moves the field of view; for training patches that hold only part of the LA).
    noise_hu : image noise standard deviation (HU); random 12-45 if None.
    atria_dir : folder of the shared atria meshes; ``"default"`` looks for ``../shared/data``.
    with_mesh : also return the truth appendage surface (synthetic bodies only).
    origin : (x, y, z) mm of voxel 0; default puts the grid centre at (0, 0, 0) + offset.

    Returns
    -------
    image : sitk.Image int16, HU, LPS physical space (identity direction).
    label : sitk.Image uint8 on the same grid: 0 background, 1 atrial body, 2 appendage
        (mesh-sourced phantoms: 1 for the whole atrium). ``label`` carries no metadata;
        a description of the phantom is in ``image`` metadata key ``"phantom"`` (JSON).
    truth_laa : TriMesh (mm, closed, ostium capped by the plane where the appendage
        leaves the body) of the appendage, or None (mesh-sourced or ``with_mesh=False``).
        ``truth_laa.meta`` holds ``ostium_origin``, ``ostium_normal`` (into the LAA),
        ``volume_ml``, ``family``.
    """
    rng = np.random.default_rng(int(seed))
    sp = np.broadcast_to(np.asarray(spacing, float), (3,)).copy()
    if np.any(sp <= 0) or np.any(sp > 5):
        raise PhantomError(f"spacing must be between 0 and 5 mm, got {tuple(sp)}")
    if shape is None:
        shape = np.ceil(np.array([150.0, 150.0, 140.0]) / sp).astype(int)
    shape = np.asarray(shape, int)
    if shape.shape != (3,) or np.any(shape < 8) or np.prod(shape) > 400 ** 3:
        raise PhantomError(f"shape must be 3 sizes of at least 8 voxels (and < 400^3 in all), got {shape}")
    if atria_dir == "default":
        atria_dir = default_atria_dir()
    atria_dir = Path(atria_dir) if atria_dir else None
    src, mesh_file = _choose_source(rng, source, atria_dir)
    if family is None:
        family = FAMILIES[int(rng.integers(len(FAMILIES)))]
    elif family not in FAMILIES:
        raise PhantomError(f"unknown appendage family {family!r}; use one of {FAMILIES}")
    C = float(contrast_hu) if contrast_hu is not None else float(rng.uniform(250, 700))

    # ---- output grid -> scene coordinates
    if origin is None:
        origin = -(shape - 1) * sp / 2 + np.asarray(offset_mm, float)
    origin = np.asarray(origin, float)
    zz, yy, xx = np.meshgrid(*[np.arange(n, dtype=np.float32) for n in shape[::-1]], indexing="ij")
    P = np.stack([origin[0] + xx * sp[0], origin[1] + yy * sp[1], origin[2] + zz * sp[2]], -1).astype(np.float32)
    del xx, yy, zz
    R = _rotation(rng, 15.0).astype(np.float32)
    warp = [_waves(rng, 6, rng.uniform(2, 6), (60, 120)) for _ in range(3)]
    Q = P @ R  # R^T p for row vectors
    Q = Q + np.stack([w(Q) for w in warp], -1)
    pv_ = max(float(sp.max()), 0.6)   # partial-volume ramp width (mm)

    # ---- the left atrium
    meta = {"seed": int(seed), "source": src, "contrast_hu": round(C, 1)}
    laa_sd = None
    if src == "synthetic":
        radii = np.array([rng.uniform(26, 40), rng.uniform(16, 25), rng.uniform(19, 30)])
        bump = _waves(rng, 8, rng.uniform(1.5, 4.0), (30, 60))
        sd_ell = sd_ellipsoid(Q, radii) + bump(Q)
        # pulmonary veins: left/right, superior/inferior, heading posterolaterally
        pvs, pv_tubes = [], []
        for sx in (1, -1):
            for sz in (1, -1):
                d = _unit([sx * rng.uniform(0.7, 1.0), rng.uniform(0.5, 0.9), sz * rng.uniform(0.2, 0.5)])
                p0 = d * radii * 0.8
                pts = np.array([p0 + d * t for t in np.linspace(0, rng.uniform(35, 55), 5)])
                r = np.full(5, rng.uniform(5, 8))
                pv_tubes.append((pts, r))
                pvs.append(p0)
        sd_pv = np.min([sd_tube(Q, p, r) for p, r in pv_tubes], axis=0)
        sd_body = smin(sd_ell, sd_pv, 3.0)
        # the appendage: anterior, left, superior
        d0 = _unit(np.array([0.75, -0.55, 0.35]) + 0.25 * rng.normal(size=3))
        surf = d0 / np.linalg.norm(d0 / radii)      # the ellipsoid surface point along d0
        r0 = rng.uniform(7.0, 12.0)
        start = surf - 3.0 * d0
        tubes = _project_laa_lobes(family, seed, surf, d0, rng.uniform(-0.5, 0.5))
        if tubes is None:                      # laa_core.synthetic absent: our own tubes
            tubes = _laa_tubes(rng, family, start, d0, r0)
            laa_sd = np.min([sd_tube(Q, p, r) for p, r in tubes], axis=0)
        else:
            laa_sd = sd_tube(Q, *tubes[0])
            for p_, r_ in tubes[1:]:
                laa_sd = smin(laa_sd, sd_tube(Q, p_, r_), 2.5)
            meta["laa_builder"] = "laa_core.synthetic"
        sd_la = smin(sd_body, laa_sd, 3.0)
        ost_o, ost_n = surf + 1.0 * d0, d0
        la_fg = sd_la < 0
        ell_dist = sd_ellipsoid(Q, radii)
        is_laa = la_fg & (((Q - ost_o) @ ost_n) > 0) & (laa_sd < 1.5) & (ell_dist > 0)
        is_pv_far = (sd_pv < 0) & (ell_dist > 2.5)       # veins beyond their ostium: not LA
        label_la = la_fg & ~is_pv_far
        mv = np.array([0.15 * radii[0], -0.45 * radii[1], -0.8 * radii[2]])
        half = radii
        meta.update(family=family, laa_labelled=True, ostium_origin=ost_o.tolist(),
                    ostium_normal=ost_n.tolist(), radii_mm=radii.round(1).tolist())
    else:
        sdf, lo, lm, name = _mesh_atrium_sdf(str(mesh_file))
        inside = sdf < 0
        cz, cy, cx = ndimage.center_of_mass(inside)
        center = lo + np.array([cx, cy, cz])
        s = rng.uniform(0.85, 1.15)
        # scene point q -> mesh point center + q / s
        mq = center + Q / s
        idx = ((mq - lo)[..., ::-1]).reshape(-1, 3).T
        sd_la = ndimage.map_coordinates(sdf, idx, order=1, mode="nearest").reshape(Q.shape[:-1]) * s
        sd_la = sd_la + _waves(rng, 6, 1.5, (30, 60))(Q)
        la_fg = sd_la < 0
        ext = np.argwhere(inside)
        half = (ext.max(0) - ext.min(0))[::-1] / 2 * s
        pvs = [(p - center) * s for p in lm.get("pvs", [])]
        pv_tubes = []
        for p0 in pvs:
            d = _unit(p0 + np.array([0, 8.0, 0]))
            pts = np.array([p0 + d * t for t in np.linspace(-3, rng.uniform(30, 45), 5)])
            pv_tubes.append((pts, np.full(5, rng.uniform(5, 7.5))))
        sd_pv = np.min([sd_tube(Q, p, r) for p, r in pv_tubes], axis=0) if pv_tubes else np.full(Q.shape[:-1], 1e4, np.float32)
        is_pv_far = (sd_pv < 0) & ~la_fg
        label_la = la_fg
        is_laa = np.zeros_like(la_fg)
        mv = (lm["mv"] - center) * s if lm.get("mv") is not None else np.array([0, -0.5 * half[1], -0.8 * half[2]])
        meta.update(family=None, laa_labelled=False, mesh=name, scale=round(s, 3))
        family = None
    sd_blood_la = np.minimum(sd_la, sd_pv)

    # ---- neighbours (scene frame)
    a, b, c = half
    gap = lambda lo_, hi_: rng.uniform(lo_, hi_)      # noqa: E731  (mm of tissue between blood pools)
    n_mv = _unit(mv + np.array([0.0, -0.3 * b, -0.3 * c]))
    u_lv = _unit(0.5 * n_mv + 0.5 * _unit([0.55, -0.6, -0.55]))
    lv_r = np.array([rng.uniform(20, 27), rng.uniform(20, 27), rng.uniform(35, 45)])
    lv_c = mv + n_mv * gap(2, 6) + u_lv * lv_r[2] * 0.9
    # ellipsoid with long axis u_lv: rotate points into its frame
    ez = u_lv
    ex = _unit(np.cross([0, 1.0, 0], ez))
    ey = np.cross(ez, ex)
    Mlv = np.stack([ex, ey, ez]).astype(np.float32)
    sd_lv = sd_ellipsoid((Q - lv_c) @ Mlv.T, lv_r)
    g_lv = gap(1.5, 5.0)
    lv_blood = np.maximum(sd_lv, g_lv - sd_blood_la)
    if rng.random() < 0.65:
        # an open mitral valve: LA and LV blood pools continuous through the orifice; the LA label
        # ends at the atrium's own wall surface there (the annulus), the rest is LV (background)
        r_mv = rng.uniform(9, 15)
        mit = sd_tube(Q, np.array([mv - 4.0 * n_mv, lv_c]), np.array([r_mv, 0.8 * r_mv]))
        lv_blood = np.minimum(lv_blood, mit)
        meta["mitral_open"] = True
    # aorta: root anterior of the LA, ascending, arch, descending posterior-left
    ar = rng.uniform(12, 16)
    root = np.array([-0.1 * a, -b - ar - gap(3, 10), -0.3 * c])
    arch_top = np.array([-0.05 * a, -0.2 * b, c + rng.uniform(25, 40)])
    desc = np.array([0.35 * a + rng.uniform(0, 10), b + rng.uniform(18, 30), 0.0])
    ao_pts = np.array([root, root + [0, 0, 0.8 * c], arch_top + [0, -0.6 * b, 0], arch_top,
                       [desc[0], desc[1], arch_top[2] - 5], [desc[0], desc[1], 0], [desc[0], desc[1], -3 * c]])
    ao_r = np.array([ar, ar, ar * 0.95, ar * 0.85, 0.75 * ar, 0.72 * ar, 0.7 * ar])
    sd_ao = sd_tube(Q, ao_pts, ao_r)
    # pulmonary artery: from RV outflow anterior, up, bifurcating over the LA roof
    pr = rng.uniform(11, 15)
    mpa0 = np.array([0.2 * a, -b - 2 * ar - pr, -0.1 * c])
    bif = np.array([0.1 * a, -0.4 * b, c + rng.uniform(8, 18)])
    lpa = [bif, bif + [0.8 * a, 0.5 * b, 2], bif + [1.4 * a, 1.2 * b, -6]]
    rpa = [bif, bif + [-0.9 * a, 0.4 * b, -3], bif + [-1.6 * a, 0.9 * b, -8]]
    sd_pa = np.minimum(sd_tube(Q, np.array([mpa0, bif]), np.array([pr, pr])),
                       np.minimum(sd_tube(Q, np.array(lpa), np.array([0.8 * pr, 0.7 * pr, 0.6 * pr])),
                                  sd_tube(Q, np.array(rpa), np.array([0.8 * pr, 0.7 * pr, 0.6 * pr]))))
    # right heart
    ra_c = np.array([-a - rng.uniform(18, 28), rng.uniform(-15, 5), rng.uniform(-10, 5)])
    sd_ra = sd_ellipsoid(Q - ra_c, [rng.uniform(20, 27), rng.uniform(20, 26), rng.uniform(25, 32)])
    rv_c = lv_c + np.array([-rng.uniform(30, 40), -rng.uniform(15, 25), rng.uniform(0, 10)])
    sd_rv = sd_ellipsoid(Q - rv_c, [rng.uniform(25, 32), rng.uniform(16, 22), rng.uniform(30, 38)])
    keep_off = lambda sd, g: np.maximum(sd, g - sd_blood_la)   # noqa: E731  never touches the LA
    sd_ao = keep_off(sd_ao, gap(1.5, 5))
    sd_pa = keep_off(np.maximum(sd_pa, gap(1.0, 3) - sd_ao), gap(0.8, 5))
    sd_ra = keep_off(sd_ra, gap(2, 6))
    sd_rv = np.maximum(keep_off(sd_rv, gap(2, 6)), 3.0 - sd_lv)
    # superior vena cava: right of the aorta, often dense contrast from the injection
    svc_r = rng.uniform(8, 11)
    svc_top = ra_c + np.array([rng.uniform(0, 10), rng.uniform(-5, 5), 0.0])
    sd_svc = sd_tube(Q, np.array([svc_top + [0, 0, 10.0], svc_top + [0, 0, c + 90.0]]), np.array([svc_r, svc_r]))
    sd_svc = np.maximum(keep_off(sd_svc, gap(2, 6)), gap(1, 4) - sd_ao)

    # ---- intensities (painter's algorithm)
    tex = _waves(rng, 6, 1.0, (15, 40))(Q)           # smooth texture in [-1, 1]
    flat = np.stack([Q[..., 0], Q[..., 1] - 20.0, np.zeros_like(Q[..., 0])], -1)
    thorax = sd_ellipsoid(flat, [rng.uniform(125, 155), rng.uniform(85, 105), 1e6])
    img = np.full(Q.shape[:-1], -1000.0, np.float32)                       # outside air
    img += _occ(thorax - rng.uniform(15, 30), pv_) * (rng.uniform(-110, 20) + 1000)   # chest wall
    lung = -850 + 60 * tex
    img = img * (1 - _occ(thorax, pv_)) + lung * _occ(thorax, pv_)
    # lung vessels: small bright tubes (contrast-filled pulmonary vessels)
    for _ in range(int(rng.integers(4, 10))):
        p0 = rng.uniform([-110, -60, -60], [110, 90, 60])
        d = _unit(rng.normal(size=3))
        pts = np.array([p0, p0 + d * rng.uniform(15, 40)])
        ves = sd_tube(Q, pts, np.full(2, rng.uniform(1.2, 3.0)))
        img = _paint(img, _occ(np.maximum(ves, -thorax), pv_), C * rng.uniform(0.5, 1.0))
    # mediastinum: pericardial fat around the heart, soft tissue
    heart_sd = np.minimum.reduce([sd_blood_la - 6, sd_lv - 10, sd_rv - 6, sd_ra - 5, sd_ao - 4, sd_pa - 4,
                                  sd_svc - 2])
    heart_sd = heart_sd + _waves(rng, 6, 4.0, (30, 60))(Q)
    fat = rng.uniform(-120, -70) + 30 * tex
    img = _paint(img, _occ(heart_sd - rng.uniform(4, 12), 3.0), fat)
    myo = rng.uniform(50, 150)
    img = _paint(img, _occ(heart_sd, 2.0), myo + 15 * tex)
    # spine and ribs, sternum
    sp_c = np.array([0.0, b + rng.uniform(40, 55)])
    r_vb = rng.uniform(16, 21)
    d_vb = np.hypot(Q[..., 0] - sp_c[0], Q[..., 1] - sp_c[1]) - r_vb
    bone = rng.uniform(200, 350)
    img = _paint(img, _occ(d_vb - 2.0, pv_), rng.uniform(700, 1100))
    img = _paint(img, _occ(d_vb + 2.0, pv_), bone)
    canal = np.hypot(Q[..., 0], Q[..., 1] - (sp_c[1] + r_vb + 9)) - 7
    img = _paint(img, _occ(canal, pv_), 20.0)
    ang = np.arctan2(Q[..., 1] - 20.0, Q[..., 0] / 1.4)
    rib_z = np.mod(Q[..., 2] + rng.uniform(0, 30), 30.0) - 15.0
    rib = np.hypot(thorax + 6, rib_z * 0.9) - 5.0
    rib = np.where(np.abs(np.sin(ang)) > 0.25, rib, 1e4)
    img = _paint(img, _occ(rib, pv_), rng.uniform(400, 900))
    stern = np.maximum(np.abs(Q[..., 0]) - 14, np.abs(thorax + 8) - 5)
    stern = np.where(Q[..., 1] < 0, stern, 1e4)
    img = _paint(img, _occ(stern, pv_), rng.uniform(300, 600))
    # esophagus between LA and spine
    eso = np.hypot(Q[..., 0] + rng.uniform(-12, 5), Q[..., 1] - (b + rng.uniform(10, 18))) - rng.uniform(6, 9)
    img = _paint(img, _occ(np.maximum(eso, -sd_blood_la + 1.5), pv_), 40.0)
    # blood pools
    img = _paint(img, _occ(sd_ra, pv_), C * rng.uniform(0.2, 1.1) + rng.uniform(40, 200) * tex)
    img = _paint(img, _occ(sd_rv, pv_), C * rng.uniform(0.3, 1.1) + rng.uniform(20, 120) * tex)
    img = _paint(img, _occ(sd_pa, pv_), C * rng.uniform(0.6, 1.3))
    img = _paint(img, _occ(sd_svc, pv_), min(2500.0, C * rng.uniform(0.4, 3.5)))
    img = _paint(img, _occ(sd_ao, pv_), C * rng.uniform(0.9, 1.25))
    img = _paint(img, _occ(lv_blood, pv_), C * rng.uniform(0.9, 1.15))
    la_val = C + 15 * tex
    img = _paint(img, _occ(sd_blood_la, pv_), la_val)
    if laa_sd is not None and rng.random() < 0.15:              # poor LAA filling near the tip
        tip = tubes[0][0][-1]
        defect = np.linalg.norm(Q - tip, axis=-1) - rng.uniform(5, 12)
        img = _paint(img, _occ(np.maximum(defect, laa_sd), pv_) * rng.uniform(0.3, 0.7), 120.0)
    # point-spread function, noise
    psf = rng.uniform(0.4, 1.0)
    img = ndimage.gaussian_filter(img, psf / sp[::-1])
    sigma_n = float(noise_hu) if noise_hu is not None else float(rng.uniform(12, 45))
    noise = ndimage.gaussian_filter(rng.normal(size=img.shape).astype(np.float32), 0.6 / np.minimum(sp[::-1], 1.0) * 0.5)
    noise *= sigma_n / max(float(noise.std()), 1e-6)
    img = np.clip(np.rint(img + noise), -1024, 3071).astype(np.int16)

    lab = np.zeros(img.shape, np.uint8)
    lab[label_la] = BODY
    lab[is_laa & label_la] = APPENDAGE
    meta.update(psf_mm=round(psf, 2), noise_hu=round(sigma_n, 1), rotation=R.round(4).tolist(),
                la_volume_ml=round(float(label_la.sum() * sp.prod() / 1000), 2),
                laa_volume_ml=round(float((lab == APPENDAGE).sum() * sp.prod() / 1000), 2))
    image = _to_sitk(img, sp, origin)
    label = _to_sitk(lab, sp, origin)
    import json
    image.SetMetaData("phantom", json.dumps(meta))
    truth = None
    if with_mesh and src == "synthetic" and (lab == APPENDAGE).any():
        truth = _truth_mesh(lab == APPENDAGE, sp, origin)
        o, n = _ostium_from_labels(lab, sp, origin)
        truth.meta.update(ostium_origin=o.tolist(), ostium_normal=n.tolist(),
                          volume_ml=meta["laa_volume_ml"], family=family, seed=int(seed))
    return image, label, truth


def _paint(img, occ, value):
    """Composite ``value`` over ``img`` with occupancy ``occ`` in [0, 1]."""
    return img * (1 - occ) + value * occ


def _to_sitk(arr, sp, origin) -> sitk.Image:
    im = sitk.GetImageFromArray(arr)
    im.SetSpacing(tuple(float(s) for s in sp))
    im.SetOrigin(tuple(float(o) for o in origin))
    return im


def _truth_mesh(mask: np.ndarray, sp, origin) -> TriMesh:
    """Surface (mm) of a boolean (z,y,x) mask on the grid: marching cubes of the smoothed mask."""
    import pyvista as pv

    m = np.pad(mask.astype(np.float32), 2)
    m = ndimage.gaussian_filter(m, 0.7)
    grid = pv.ImageData(dimensions=m.shape[::-1], spacing=tuple(sp),
                        origin=tuple(np.asarray(origin) - 2 * np.asarray(sp)))
    grid.point_data["m"] = m.ravel()
    surf = grid.contour([0.5], scalars="m").triangulate().clean()
    surf = surf.connectivity("largest")
    faces = np.asarray(surf.faces).reshape(-1, 4)[:, 1:]
    return TriMesh(np.asarray(surf.points, float), faces)


def _ostium_from_labels(lab, sp, origin):
    """Ostium centre (mm) and unit normal into the LAA, from the body/appendage label interface."""
    laa = lab == APPENDAGE
    touch = laa & ndimage.binary_dilation(lab == BODY, iterations=1)
    to_mm = lambda ijk: np.asarray(origin) + ijk[:, ::-1] * np.asarray(sp)   # noqa: E731  (z,y,x) -> xyz
    o = to_mm(np.argwhere(touch)).mean(0) if touch.any() else to_mm(np.argwhere(laa)).mean(0)
    n = to_mm(np.argwhere(laa)).mean(0) - o
    return o, n / max(np.linalg.norm(n), 1e-9)


def phantom_description(image: sitk.Image) -> dict:
    """The phantom's random choices stored in ``image`` metadata (``{}`` for other images)."""
    import json

    return json.loads(image.GetMetaData("phantom")) if image.HasMetaDataKey("phantom") else {}
