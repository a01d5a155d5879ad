"""Import plausibility checks for atrium and LAA meshes: units, holes, a closed surface or a
whole atrium where an LAA is expected. Run before anything enters a project.

Each check returns a list of :class:`Finding` (``level`` "refuse" or "warn", a sentence
naming the problem and what to do). :func:`enforce` raises :class:`ImportCheckError` on
the first refusal and returns the warnings' messages. All sizes in mm, volumes in mL.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from laa_core.io.mesh import TriMesh
from laa_core.surface.errors import SurfaceError
from laa_core.surface.plane import Plane, polygon_area_2d
from laa_core.surface.topology import boundary_loops, cap_holes, signed_volume

#: Bounding-box diagonals (mm) of a left atrium surface (with vein stubs) and of an LAA;
#: outside ``*_WARN`` a warning, outside ``*_REFUSE`` a refusal (units: m, cm, um, x1000).
#: The LAA's lower bound: the 47 LAAs cut from the nine shared atria (reader's and automatic
#: planes, and their copies scaled x0.8), the CT fixture and 12 phantoms (their true planes)
#: are 26-69 mm across (1.0-17.7 mL); every cut the ostium benchmarks (sets 1-7) kept has an
#: ostium or a depth of at least 15.8 mm. In cm they are 2.6-6.9 "mm" across: below 10 mm is
#: refused (a cm mesh of any appendage up to 100 mm across).
ATRIUM_WARN = (50.0, 300.0)
ATRIUM_REFUSE = (30.0, 1000.0)  # the shared atria, the CT's and 8 phantoms: 100-184 mm; in cm 10-18
LAA_WARN = (12.0, 90.0)
LAA_REFUSE = (10.0, 400.0)
#: An "LAA" larger than this (mL enclosed with its ostium closed) is a whole atrium.
LAA_MAX_ML = 40.0


#: An atrium surface with this many holes (besides cut veins and the mitral opening) is
#: refused: a segmentation's surface has a few defects (the shared atria: 0-2), a torn or
#: partly deleted one has dozens (an atrium whose appendage was cut away by deleting faces:
#: 30 loops of 1-9 mm), and closing them all makes up the shape where it matters (a patched
#: stump was taken for an appendage).
MAX_HOLES = 10


class ImportCheckError(SurfaceError):
    """A mesh that must not enter the project (the message names the problem)."""


@dataclass
class Finding:
    level: str  # "refuse" or "warn"
    message: str


@dataclass
class Opening:
    """A boundary loop of an open surface: what it looks like."""

    kind: str  # "mitral", "vein" or "hole"
    center: np.ndarray  # (3,) mm
    diameter_mm: float
    n_edges: int


def _loop_frame(mesh: TriMesh, loop: np.ndarray):
    pts = mesh.verts[loop]
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    n = vt[2]
    pl = Plane(c, n)
    area = polygon_area_2d(pl.to_2d(pts))
    d = 2.0 * np.sqrt(area / np.pi)
    flat = float(np.sqrt(np.mean(((pts - c) @ n) ** 2)))
    return c, n, d, flat


#: A cut vein's wall near its loop runs along the tube's axis (a tube cut across, flaring by
#: up to ~20 deg): the RMS |cos| between the rim's face normals and the axis (the normals'
#: principal direction nearest the loop's normal) is 0.13-0.35 on the 30 cut veins of the
#: shared shape-model atria and their re-meshed and decimated copies. A hole punched in the
#: face of a wall has the wall facing along its axis: |cos| -> 1 on a flat wall,
#: sqrt(1 - (a/R)^2) for a hole of radius a in a wall of radius R (0.47-0.84 for 2.5-5 mm
#: holes in the shared appendages). The limit: sin(25 deg), a wall tilted more than 65 deg from
#: the loop's plane.
MAX_RIM_ALIGNMENT = 0.42
#: The rim: faces whose centroid lies within this of the loop (mm; one to three rings of
#: triangles on meshes of 1-3 mm edges).
RIM_MM = 3.0
#: On a staircase (a binary mask meshed without smoothing, :func:`_terrace_patch`) the terraces
#: of a wall tilted to the slices face along a vein's axis and inflate the rim's |cos|: cut
#: veins were closed as holes, lost the "reaches a cut loop => vein" exclusion and outscored the
#: appendage (issue 12, session 10: kit_ssm_la_02 and _06 on thick slices, rims 0.43-0.51). A
#: loop that passes the flatness, collar and tube tests but not the rim test is judged again with
#: each rim face's normal averaged over STAIR_RIM_PATCH x the terrace step (the wall the terraces
#: approximate), against the same limit. Session 11, thick-slice staircases of the ten
#: development bases (2.2-4.0 mm slices, across or at random to the appendage; two per base):
#: of the 55 cut veins of 14 of them that pass the other tests 28 had rims >= 0.42 face by face
#: (0.27-0.61), 3 averaged over one step (0.06-0.61; 4 over 1.5 steps, 14 over 2); of 152 holes
#: punched in the appendages of all 20
#: (3-7 mm at the tip, half-way, the neck) one passes the other tests (a 5 mm hole at the tip of
#: kit_ssm_la_07 on 4 mm slices: 0.72 face by face, 0.73 over one step, 0.29 over 1.5 steps).
STAIR_RIM_PATCH = 1.0


def rim_alignment(mesh: TriMesh, loop: np.ndarray, axis: np.ndarray, radius: float = RIM_MM,
                  patch_mm: float | None = None) -> float:
    """RMS ``|cos|`` (area-weighted) between the normals of the faces within ``radius`` mm of
    the boundary ``loop`` (vertex indices) and the rim's axis: the principal direction of
    those normals nearest the loop's unit normal ``axis`` (3,) (an obliquely cut tube's axis
    is not its loop's normal). About 0 for a tube cut across, toward 1 for a hole in the face
    of a wall.

    ``patch_mm`` (on a staircase, :func:`_terrace_patch`): each rim face's normal is
    then the area-weighted mean normal of the faces whose centroids lie within that distance of
    its own, the normal of the wall the terraces approximate rather than of one terrace."""
    from scipy.spatial import cKDTree

    f = mesh.faces
    v = mesh.verts[f]
    cen = v.mean(axis=1)
    near = cKDTree(mesh.verts[loop]).query(cen, distance_upper_bound=radius)[0] < radius
    if not near.any():
        return 0.0
    cr = np.cross(v[near, 1] - v[near, 0], v[near, 2] - v[near, 0])
    area = np.linalg.norm(cr, axis=1)
    if patch_mm:
        allcr = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        nb = cKDTree(cen).query_ball_point(cen[near], float(patch_mm))
        rows = np.repeat(np.arange(len(nb)), [len(j) for j in nb])
        cols = np.concatenate([np.asarray(j, np.int64) for j in nb])
        summed = np.zeros((len(nb), 3))
        np.add.at(summed, rows, allcr[cols])
        nrm = summed / np.maximum(np.linalg.norm(summed, axis=1), 1e-12)[:, None]
    else:
        nrm = cr / np.maximum(area, 1e-12)[:, None]
    cov = (nrm * area[:, None]).T @ nrm / max(np.sum(area), 1e-12)
    w, vec = np.linalg.eigh(cov)
    k = int(np.argmax(np.abs(vec.T @ axis)))
    return float(np.sqrt(max(w[k], 0.0)))


def _terrace_patch(mesh: TriMesh) -> float | None:
    """:data:`STAIR_RIM_PATCH` x the terrace step (mm) of a staircase surface
    (:func:`laa_core.surface.ostium.staircase` at least
    :data:`~laa_core.surface.ostium.STAIR_MIN_FRACTION`, terraces on evenly spaced planes:
    :func:`~laa_core.surface.ostium.terrace_step`), else None: the rim's averaging radius."""
    from laa_core.surface.ostium import STAIR_MIN_FRACTION, staircase, terrace_step

    fraction, axis = staircase(mesh)
    step = terrace_step(mesh, axis) if fraction >= STAIR_MIN_FRACTION else None
    return None if step is None else STAIR_RIM_PATCH * step


def classify_openings(mesh: TriMesh) -> list[Opening]:
    """Every boundary loop of ``mesh`` as "mitral" (the largest, if at least 15 mm across),
    "vein" (a flat loop at the end of a tube or of a stub on the body, whose wall runs along
    the loop's axis: :func:`rim_alignment`; on a staircase judged on the normals averaged over
    a terrace step, :data:`STAIR_RIM_PATCH`) or "hole" (anything else: a defect of the
    surface, e.g. punched in an appendage's tip or side). Largest first."""
    from laa_core.surface.ostium import LocalSections

    loops = boundary_loops(mesh)
    if not loops:
        return []
    capped, _ = cap_holes(mesh)
    sections = LocalSections(capped, radius=60.0)
    out = []
    patch = None  # the staircase's terrace step, measured once when a loop needs it (0: none)
    for k, loop in enumerate(loops):
        c, n, d, flat = _loop_frame(mesh, loop)
        if k == 0 and d >= 15.0 and len(loops) > 1:
            out.append(Opening("mitral", c, d, len(loop)))
            continue
        # Inward: the side where the surface near the loop lies. A cut vein is a flat loop
        # with a tube behind it (the section 3 mm in has about the loop's size) or, for a
        # stub cut at the body, the body itself (a section many times wider, or none closed
        # around the point); a hole in a wall or at a tip has the wall's curve behind it.
        near = mesh.verts[np.linalg.norm(mesh.verts - c, axis=1) < max(d, 10.0)]
        side = np.sign(np.mean((near - c) @ n)) or 1.0
        def ratio(depth):
            sec = sections.section(c + side * depth * n, n)
            return np.inf if sec is None or d <= 0 else 2.0 * np.sqrt(sec[0] / np.pi) / d

        r1, r3 = ratio(1.0), ratio(3.0)
        # Even a stub cut at the body has a collar: 1 mm in, the section is the loop's size
        # (0.90-1.11 on the shared atria's cut veins); a hole in a wall has the wall's
        # lengthwise section there (4x) or none closed around the point.
        collar = 0.6 <= r1 <= 1.6
        # And its wall runs along the loop's axis (a tube cut across): a hole in the face of
        # a wall (an appendage's tip or side, the body) has the wall facing along it.
        rest = flat < 0.15 * d and d >= 2.0 and collar and (0.6 <= r3 <= 1.6 or r3 >= 3.5)
        along = rest and rim_alignment(mesh, loop, n) < MAX_RIM_ALIGNMENT
        if rest and not along:
            # On a staircase the terraces facing along a vein's axis inflate the rim's |cos|
            # (:data:`STAIR_RIM_PATCH`): a flat loop with a collar and a tube behind it is judged
            # on the wall the terraces approximate (normals averaged over one terrace step).
            if patch is None:
                patch = _terrace_patch(mesh) or 0.0
            along = bool(patch) and rim_alignment(mesh, loop, n, patch_mm=patch) < MAX_RIM_ALIGNMENT
        out.append(Opening("vein" if along else "hole", c, d, len(loop)))
    return out


def _diag(mesh: TriMesh) -> float:
    return float(np.linalg.norm(np.ptp(mesh.verts, axis=0)))


def _size_finding(diag: float, what: str, warn, refuse, typical: str) -> list[Finding]:
    if diag > refuse[1]:
        return [Finding("refuse", f"the {what} is {diag / 1000:.1f} m across ({diag:.0f} mm): far larger than "
                                  f"{typical}; the file is probably in micrometres or scaled x1000 - "
                                  "convert it to mm")]
    if diag < refuse[0]:
        unit = next((f"in {u} (x{k}: {diag * k:.0f} mm across)" for u, k in (("centimetres", 10), ("metres", 1000))
                     if warn[0] <= diag * k <= warn[1]), "in metres or centimetres")
        return [Finding("refuse", f"the {what} is only {diag:.2f} mm across: {typical}; the file is "
                                  f"probably {unit} - convert it to mm")]
    if not (warn[0] <= diag <= warn[1]):
        return [Finding("warn", f"the {what} is {diag:.0f} mm across, unusual for {typical}: check its units")]
    return []


def check_atrium(mesh: TriMesh) -> list[Finding]:
    """Findings for a left-atrium surface about to be imported (``import-atrium``)."""
    out = _size_finding(_diag(mesh), "atrium surface", ATRIUM_WARN, ATRIUM_REFUSE,
                        "a left atrium (about 60-200 mm)")
    if any(f.level == "refuse" for f in out):
        return out
    holes = [o for o in classify_openings(mesh) if o.kind == "hole"]
    if len(holes) >= MAX_HOLES:
        out.append(Finding("refuse", f"the atrium surface has {len(holes)} holes that are neither cut veins nor "
                                     "the mitral opening: it is broken (a torn or partly deleted surface), and "
                                     "closing them would invent its shape; repair the segmentation or the mesh"))
        return out
    if holes:
        big = max(holes, key=lambda o: o.diameter_mm)
        out.append(Finding("warn", f"the atrium surface has {len(holes)} hole(s) that are neither cut veins nor "
                                   f"the mitral opening (the largest {big.diameter_mm:.0f} mm across at "
                                   f"{' '.join(f'{x:.0f}' for x in big.center)} mm): the surface may be "
                                   "incomplete; check the proposed ostium, or give the LAA tip"))
    if not boundary_loops(mesh):
        capped = mesh
    else:
        capped, _ = cap_holes(mesh)
    vol = abs(signed_volume(capped)) / 1000.0
    if vol < 15.0 and not any(f.level == "refuse" for f in out):
        out.append(Finding("warn", f"the atrium encloses only {vol:.1f} mL (a left atrium: 40-200 mL): "
                                   "is this an LAA or part of an atrium?"))
    return out


def check_laa(mesh: TriMesh) -> list[Finding]:
    """Findings for an LAA surface about to enter the cohort (``project add``)."""
    diag = _diag(mesh)
    out = _size_finding(diag, "LAA mesh", LAA_WARN, LAA_REFUSE, "an appendage (about 15-80 mm)")
    if any(f.level == "refuse" for f in out):
        return out
    loops = boundary_loops(mesh)
    capped = cap_holes(mesh)[0] if loops else mesh
    vol = abs(signed_volume(capped)) / 1000.0
    if not loops:
        whole = " - it looks like a whole atrium" if vol > LAA_MAX_ML else ""
        return [Finding("refuse", f"the LAA mesh is a closed surface ({vol:.0f} mL{whole}): an LAA is open at "
                                  "its ostium (one boundary loop); import an atrium with 'import-atrium' "
                                  "to have its appendage cut off")]
    if vol > LAA_MAX_ML:
        out.append(Finding("refuse", f"the LAA mesh encloses {vol:.0f} mL with its openings closed (an "
                                     f"appendage: 2-20 mL): it looks like a whole atrium; import it with "
                                     "'import-atrium' to have its appendage cut off"))
        return out
    if len(loops) > 1:
        sizes = ", ".join(f"{len(b)}" for b in loops[1:4])
        out.append(Finding("warn", f"the LAA mesh has {len(loops) - 1} hole(s) besides its ostium (boundary loops of "
                                   f"{sizes} edges): the shape there is missing"))
    return out


def enforce(findings: list[Finding], name: str = "") -> list[str]:
    """Raise :class:`ImportCheckError` for the first refusal (prefixed by ``name``); else
    return the warnings' messages."""
    prefix = f"{name}: " if name else ""
    for f in findings:
        if f.level == "refuse":
            raise ImportCheckError(prefix + f.message)
    return [f.message for f in findings if f.level == "warn"]


def close_holes(mesh: TriMesh) -> tuple[TriMesh, int]:
    """``mesh`` with its "hole" loops (:func:`classify_openings`) closed by a fan from their
    centroid (cut veins and the mitral opening stay open); returns ``(mesh, n_closed)``."""
    loops = boundary_loops(mesh)
    if not loops:
        return mesh, 0
    kinds = classify_openings(mesh)
    verts, faces = [mesh.verts], [mesh.faces]
    nv = mesh.n_verts
    n = 0
    for loop, o in zip(loops, kinds):
        if o.kind != "hole":
            continue
        verts.append(mesh.verts[loop].mean(axis=0)[None])
        faces.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), nv)], axis=1))
        nv += 1
        n += 1
    if not n:
        return mesh, 0
    return TriMesh(np.vstack(verts), np.vstack(faces), dict(mesh.meta)), n


def prepare_atrium(mesh: TriMesh, name: str = "") -> tuple[TriMesh, list[str]]:
    """The import's checks on an atrium surface: refuse (:class:`ImportCheckError`) or
    warn (:func:`check_atrium`), then close its holes so that an appendage with a hole is
    still found as a blind pouch. Returns ``(mesh, warnings)``."""
    warnings = enforce(check_atrium(mesh), name)
    mesh, n = close_holes(mesh)
    if n:
        warnings.append(f"closed {n} hole(s) of the atrium surface before looking for the appendage")
    return mesh, warnings
