"""The import pipeline: CT or atrium surface -> ostium plane -> clipped LAA -> the project store.

Each function takes a :class:`laa_core.cohort.store.Project` (or a project folder),
stores every intermediate (scan, model mask, atrium, plane, LAA mesh, measurements)
so that the GUI and a rerun can pick up from any step, and returns a summary dict::

    {"patient_id": str, "plane": Plane.to_dict(), "measurements": dict,
     "laa": TriMesh, "atrium": TriMesh, "warnings": [str, ...],
     "apex": [x, y, z], "apex_source": "given" | "auto" | "appendage label"}

The GUI calls the same functions (in a worker thread).
"""
from __future__ import annotations

import contextlib
import json
import logging
from pathlib import Path

import numpy as np

from laa_core.io.mesh import MeshError, TriMesh, load_mesh, save_mesh
from laa_core.io.mesh_check import check_mesh
from laa_core.surface.errors import SurfaceError

log = logging.getLogger(__name__)

#: What :func:`export` can write.
EXPORT_WHAT = ("laa", "atrium", "mask", "plane", "measurements")
MESH_EXPORT_SUFFIXES = (".stl", ".ply", ".vtp", ".vtk", ".obj", ".off")


class PipelineError(ValueError):
    """A pipeline step that cannot run (a message the user can act on)."""


@contextlib.contextmanager
def _project(project, create: bool = False):
    """Yield an open Project for a Project or a folder (opened/created here, closed after)."""
    from laa_core.cohort.store import Project

    if isinstance(project, Project):
        yield project
        return
    root = Path(project)
    if create and not (root / "project.sqlite").exists():
        p = Project.create(root)
    else:
        p = Project.open(root)
    try:
        yield p
    finally:
        p.close()


#: A label image that marks more than this fraction of the scan's voxels as atrium is not an atrium
#: segmentation (a mask of all ones, an inverted mask): its surface would be the scan's box.
MAX_LABEL_FRACTION = 0.9
#: The CNN's atrium (body + appendage) below this (mL) is no atrium: adult left atria are about
#: 40-200 mL (the shared CT's: 120 mL); the heart mask of the shared CT imported as its CT gave a
#: 2 mm thin sheet of 0.6 mL, 33 mm across, which passed the speck bound and was stored.
MIN_ATRIUM_ML = 10.0


def check_labels(mask, name: str = "the scan", warnings=(), min_ml: float = 0.0) -> None:
    """Raise :class:`PipelineError` unless the label image ``mask`` (sitk, 0 background, 1 atrial
    body, 2 appendage) holds an atrium: at least one voxel labelled 1 or 2, at most
    :data:`MAX_LABEL_FRACTION` of all voxels, and at least ``min_ml`` mL (the CNN's output:
    :data:`MIN_ATRIUM_ML`). ``name`` is the scan the labels are of;
    ``warnings`` (the scan's, e.g. intensities that are not HU) are added to the message."""
    import SimpleITK as sitk

    arr = sitk.GetArrayViewFromImage(mask)
    fg = np.isin(arr, (1, 2))
    frac = float(fg.mean()) if fg.size else 0.0
    why = "".join(f"; {w}" for w in warnings)
    if not fg.any():
        raise PipelineError(f"no left atrium was found in {name} (the segmentation is empty): it needs a "
                            f"contrast-enhanced cardiac CT in Hounsfield units{why}")
    if frac > MAX_LABEL_FRACTION:
        raise PipelineError(f"the segmentation of {name} marks {100 * frac:.0f} % of the scan as atrium: that "
                            f"is not an atrium (an inverted or all-ones mask){why}")
    from laa_core.surface.plausibility import ATRIUM_REFUSE

    idx = np.argwhere(fg)
    across = float(np.linalg.norm((idx.max(axis=0) - idx.min(axis=0) + 1)[::-1] * np.asarray(mask.GetSpacing())))
    if across < ATRIUM_REFUSE[0]:  # a speck: its surface would be refused as an atrium in cm
        raise PipelineError(f"no left atrium was found in {name}: the segmentation marks only {len(idx)} voxels, "
                            f"{across:.0f} mm across (a left atrium: about 60-200 mm); it needs a "
                            f"contrast-enhanced cardiac CT in Hounsfield units{why}")
    ml = len(idx) * float(np.prod(mask.GetSpacing())) / 1000.0
    if ml < min_ml:
        raise PipelineError(f"no left atrium was found in {name}: the segmentation marks only {ml:.1f} mL "
                            f"({len(idx)} voxels; a left atrium: about 40-200 mL); it needs a "
                            f"contrast-enhanced cardiac CT in Hounsfield units{why}")


def check_cnn_labels(mask, name: str = "the scan", warnings=()) -> None:
    """:func:`check_labels` for the CNN's output, with the atrium's lower bound
    :data:`MIN_ATRIUM_ML`: the one check before a CNN mask is stored, by ``import-ct`` and by the
    GUI's Run CNN (``app.job_targets.segment_patient``)."""
    check_labels(mask, name, warnings, min_ml=MIN_ATRIUM_ML)


def check_apex(apex):
    """``apex`` (a given LAA tip, mm) as a (3,) float array, or None; raises :class:`PipelineError`
    unless it is three finite numbers. Checked before anything is stored or segmented: a typo in
    the tip must not replace a patient's atrium."""
    if apex is None:
        return None
    a = np.asarray(apex, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise PipelineError(f"the LAA tip (apex) must be three finite numbers x y z in mm, got {list(apex)}")
    return a


def _apex_text(apex) -> str:
    return " ".join(f"{x:.6g}" for x in apex)


def check_apex_near(apex, atrium: TriMesh) -> None:
    """Raise :class:`PipelineError` when the given LAA tip ``apex`` ((3,) mm, or None: nothing
    to check) is farther than :data:`laa_core.surface.ostium.MAX_APEX_GAP_MM` from every vertex
    of ``atrium``: the limit the ostium search refuses beyond, checked here before the atrium
    is stored (a typo in the tip must not replace a patient's atrium)."""
    from laa_core.surface.ostium import MAX_APEX_GAP_MM

    if apex is None or not atrium.n_verts:
        return
    gap = float(np.min(np.linalg.norm(atrium.verts - np.asarray(apex, float), axis=1)))
    if gap > MAX_APEX_GAP_MM:
        raise PipelineError(f"the LAA tip (apex) {_apex_text(apex)} is {gap:.0f} mm from the atrium surface "
                            f"(at most {MAX_APEX_GAP_MM:.0f} mm): give a point on the appendage's tip, in the "
                            "mesh's coordinates (mm); nothing was stored")


def check_apex_in_scan(apex, image) -> None:
    """Raise :class:`PipelineError` when the given LAA tip ``apex`` ((3,) mm, or None) lies
    farther than :data:`laa_core.surface.ostium.MAX_APEX_GAP_MM` outside the physical box of the
    scan ``image`` (sitk): no atrium segmented from the scan can be near it. Checked before
    the CNN runs (minutes) and before anything is stored."""
    import itertools

    from laa_core.surface.ostium import MAX_APEX_GAP_MM

    if apex is None:
        return
    size = image.GetSize()
    corners = np.array([image.TransformContinuousIndexToPhysicalPoint([c - 0.5 for c in idx])
                        for idx in itertools.product(*[(0, n) for n in size])])
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    gap = float(np.linalg.norm(np.maximum(0.0, np.maximum(lo - apex, apex - hi))))
    if gap > MAX_APEX_GAP_MM:
        raise PipelineError(f"the LAA tip (apex) {_apex_text(apex)} is {gap:.0f} mm outside the scan (which spans "
                            f"{' '.join(f'{a:.0f}..{b:.0f}' for a, b in zip(lo, hi))} mm in x y z): give a point "
                            "on the appendage's tip, in the scan's patient coordinates (mm); nothing was stored")


def _ensure_patient(project, pid: str, meta: dict | None = None) -> str:
    if pid in project.patient_ids():
        return pid
    return project.add_patient(pid, meta=meta or {})


def _checked_atrium(mesh: TriMesh) -> tuple[TriMesh, list[str]]:
    """Repair/check the atrium with :func:`laa_core.io.mesh_check.check_mesh`."""
    mesh, report = check_mesh(mesh, repair=True)
    return mesh, [f"atrium repaired: {r}" for r in report.repairs]


def clip_and_store(project, pid: str, atrium: TriMesh, plane, target_edge_mm=None) -> dict:
    """Clip ``atrium`` with ``plane``, measure, and store plane, LAA and measurements.

    An automatic proposal (``plane.meta`` from :func:`laa_core.surface.propose_plane`) is
    judged on the cut first (:func:`laa_core.surface.ostium.assess_cut`): a refused one
    raises :class:`SurfaceError` naming why, before anything is stored; its confidence and
    reason are stored with the measurements (``plane_confidence``, ``plane_reason``).
    """
    from laa_core.surface import clip_laa, measure_laa
    from laa_core.surface.ostium import assess_cut

    laa = clip_laa(atrium, plane, target_edge_mm=target_edge_mm)
    meas = measure_laa(laa, plane)
    verdict = assess_cut(plane, meas)
    if verdict["refused"]:
        raise SurfaceError(f"the automatic ostium was refused: {verdict['reason']}")
    meas["plane_source"] = plane.source
    if verdict["confidence"] is not None:
        meas["plane_confidence"] = verdict["confidence"]
        meas["plane_reason"] = verdict["reason"]
        meas["apex_source"] = (plane.meta or {}).get("apex_source", "")
    project.set_plane(pid, plane.origin, plane.normal, source=plane.source)
    project.set_mesh(pid, "laa", laa)
    project.set_measurements(pid, meas)
    warnings = []
    if verdict["unsure"]:
        warnings.append(f"the automatic ostium is unsure (confidence {verdict['confidence']:.2f}: "
                        f"{verdict['reason']}); check it in the Ostium tab or give the LAA tip")
    return {"patient_id": pid, "plane": plane.to_dict(), "measurements": meas, "laa": laa,
            "atrium": atrium, "warnings": warnings, "confidence": verdict["confidence"],
            "reason": verdict["reason"]}


def import_atrium(project, pid: str, mesh, apex=None, target_edge_mm=None, appendage_points=None,
                  on_store=None) -> dict:
    """Store an atrium surface for patient ``pid`` (added if new), then plane, clip, measure.

    ``mesh``: a :class:`TriMesh` or a mesh file path (closed atrium with appendage, mm).
    ``apex``: optional (3,) mm point on the LAA tip (else detected automatically).
    When no plane can be proposed, the atrium stays stored and a :class:`SurfaceError`
    says to place the plane by hand (``laa-studio clip``); an LAA, ostium plane, measurements
    and distances the patient had are removed then (:meth:`Project.clear_laa`; they were cut
    from the atrium this one replaces) and the message says so.
    ``on_store()``: called once, after every check and just before the first write to the
    project (the CLI says there what an existing patient is about to lose).
    """
    apex = check_apex(apex)
    name = ""
    if not isinstance(mesh, TriMesh):
        name = Path(mesh).name
        mesh = load_mesh(mesh)
    mesh, notes = _prepared_atrium(mesh, name)
    check_apex_near(apex, mesh)
    with _project(project, create=True) as p:
        if on_store is not None:
            on_store()
        pid = _ensure_patient(p, pid)
        return _store_atrium(p, pid, mesh, notes, apex, target_edge_mm, appendage_points)


def _prepared_atrium(mesh: TriMesh, name: str = "") -> tuple[TriMesh, list[str]]:
    """The atrium's checks and repairs before it is stored: ``(mesh, notes)``; raises
    :class:`laa_core.surface.plausibility.ImportCheckError` (metres, x1000, a torn surface)."""
    from laa_core.surface.plausibility import prepare_atrium

    mesh, notes = _checked_atrium(mesh)
    mesh, more = prepare_atrium(mesh, name)  # refuses metres / x1000; closes holes
    return mesh, notes + more


def _store_atrium(p, pid: str, mesh: TriMesh, notes: list[str], apex, target_edge_mm, appendage_points) -> dict:
    """Store the checked atrium ``mesh`` (:func:`_prepared_atrium`) of the existing patient
    ``pid`` of the open project ``p``, then plane, clip, measure (see :func:`import_atrium`)."""
    from laa_core.surface import propose_plane

    had_laa = pid in p.mesh_shas("laa")
    p.set_mesh(pid, "atrium", mesh)
    try:
        plane = propose_plane(mesh, apex=apex, appendage_points=appendage_points)
        out = clip_and_store(p, pid, mesh, plane, target_edge_mm)
    except SurfaceError as exc:
        hint = ("give the LAA tip (--apex X Y Z, or one click on it in the Ostium tab)" if apex is None
                else "place it with 'laa-studio clip --origin x y z --normal x y z'")
        gone = ""
        if had_laa:  # cut from the atrium just replaced: it must not stay beside the new one
            n = p.clear_laa(pid)
            gone = (f"; its old LAA, ostium plane and measurements" + (f" and {n} pair distances" if n else "")
                    + " were removed (they were cut from the atrium this one replaces)")
        raise SurfaceError(f"patient {pid}: the atrium is stored but no ostium plane was proposed "
                           f"({exc}){gone}; {hint}") from None
    out["warnings"] = list(notes) + out["warnings"] + list(out["laa"].meta.get("warnings", []))
    out["apex"] = list(plane.meta.get("apex", [])) if plane.meta else []
    out["apex_source"] = plane.meta.get("apex_source", "") if plane.meta else ""
    return out


def import_ct(project, scan_path, pid: str, device: str = "cpu", progress=None, cancel=None,
              apex=None, segmenter=None, series_uid: str | None = None, on_store=None) -> dict:
    """Load a CT (DICOM folder or volume file), segment, mesh, clip; store all of it for ``pid``.

    Without ``apex``, the tip of the appendage label (2) of the segmentation is used when
    there is one (:func:`laa_core.surface.meshing.apex_from_labels`), else the appendage is
    found from the surface's shape.

    ``segmenter``: a callable ``image -> label image`` replacing the CNN (tests, a
    user-corrected mask); default :func:`laa_core.segmentation.segment` on ``device``.
    ``series_uid``: the DICOM series to load when the folder holds several.
    ``progress(fraction, message)`` reports the steps.
    A segmentation with no atrium (or nearly all of the scan, :func:`check_labels`), a surface
    that cannot be made, and a cancel during segmentation raise before anything is stored:
    an existing patient keeps its scan and mask (a new project folder is created, empty).
    ``on_store()``: called once, after those checks and just before the first write to the
    project (the CLI says there what an existing patient is about to lose).
    """
    from laa_core.io.scan import load_scan
    from laa_core.surface import mask_to_mesh
    from laa_core.surface.plausibility import ImportCheckError
    from laa_core.surface.meshing import apex_from_labels, label_points

    def report(f, msg):
        if progress:
            progress(float(f), msg)

    apex = check_apex(apex)
    report(0.0, "loading the scan")
    scan = load_scan(scan_path, series_uid=series_uid)
    check_apex_in_scan(apex, scan.image)
    with _project(project, create=True) as p:  # opened first: a damaged project is refused at once
        if getattr(p, "read_only", False):
            raise PipelineError(f"the project {p.root} is read-only; copy it to a writable folder to import a CT")
        # Segment and mesh before anything is stored: a scan with no atrium (or a cancel) leaves no
        # half patient, and an existing patient's scan and mask are replaced only by a usable pair.
        report(0.1, "segmenting the left atrium")
        if segmenter is None:
            from laa_core.segmentation import segment

            def sub(f, msg):
                report(0.1 + 0.6 * f, f"segmentation: {msg}")

            mask = segment(scan.image, device=device, progress=sub, cancel=cancel)
        else:
            mask = segmenter(scan.image)
        check_cnn_labels(mask, Path(scan_path).name, scan.meta.get("warnings", []))
        report(0.7, "making the surface")
        try:  # the atrium's checks too, before the scan and mask are stored
            atrium, atrium_notes = _prepared_atrium(mask_to_mesh(mask))
        except ImportCheckError as exc:
            raise PipelineError(f"the left atrium segmented from {Path(scan_path).name} cannot be used ({exc}); "
                                "nothing was stored") from None
        check_apex_near(apex, atrium)
        if on_store is not None:
            on_store()
        pid = _ensure_patient(p, pid, meta={"scan": scan.meta})
        p.set_scan(pid, scan.image)
        p.set_mask(pid, "model", mask)
        report(0.8, "proposing the ostium plane and clipping")
        notes = []
        if apex is None:
            # A segmentation that labels the appendage points at its tip.
            guess = apex_from_labels(mask)
            if guess is not None:
                try:
                    out = _store_atrium(p, pid, atrium, atrium_notes, guess, None, label_points(mask))
                    out["apex_source"] = "appendage label"
                    out["warnings"] = list(scan.meta.get("warnings", [])) + out["warnings"]
                    report(1.0, "done")
                    return out
                except SurfaceError as exc:
                    notes.append(f"the appendage label did not lead to an ostium ({exc}); "
                                 "found the appendage from the surface's shape instead")
        out = _store_atrium(p, pid, atrium, atrium_notes, apex, None, None)
        out["warnings"] = notes + out["warnings"]
        out["warnings"] = list(scan.meta.get("warnings", [])) + out["warnings"]
    report(1.0, "done")
    return out


def accept_mask(project, pid: str, mask) -> dict:
    """Store ``mask`` as patient ``pid``'s reviewed segmentation and mesh its atrium surface.

    ``mask``: a uint8 label ``sitk.Image`` (1 atrial body, 2 appendage) in the stored scan's
    geometry. Stores the mask as kind ``user``, marks the patient reviewed and replaces the
    atrium surface (:func:`laa_core.surface.mask_to_mesh`). Returns
    ``{"patient_id", "atrium": TriMesh}``. An empty mask, or one that marks nearly the whole
    scan (:func:`check_labels`), raises :class:`PipelineError` before anything is stored.
    """
    import SimpleITK as sitk

    from laa_core.surface import mask_to_mesh

    if not sitk.GetArrayViewFromImage(mask).any():
        raise PipelineError(f"the mask of patient {pid} is empty: segment or paint the atrium first")
    check_labels(mask, f"patient {pid}'s scan")
    with _project(project) as p:
        p.set_mask(pid, "user", mask)
        p.set_reviewed(pid, True)
        atrium = mask_to_mesh(mask)
        p.set_mesh(pid, "atrium", atrium)
    return {"patient_id": pid, "atrium": atrium}


def reclip(project, pid: str, origin, normal, source: str = "user", target_edge_mm=None) -> dict:
    """Clip the stored atrium of ``pid`` again with the plane (origin, normal) and store the result.

    Replacing the LAA mesh invalidates the patient's distances (the store drops them).
    """
    from laa_core.surface import Plane

    with _project(project) as p:
        atrium = p.get_mesh(pid, "atrium")
        if atrium is None:
            raise PipelineError(f"patient {pid} has no atrium surface to clip; import a CT or an atrium first")
        plane = Plane(origin, normal, source)
        return clip_and_store(p, pid, atrium, plane, target_edge_mm)


def export(project, pid: str, what: str, out, force: bool = False) -> Path:
    """Write one item of patient ``pid``: ``what`` in :data:`EXPORT_WHAT`.

    ``out``: a file (its suffix picks the format: meshes .stl/.ply/.vtp/..., masks
    .nii.gz/.nii/.nrrd/.mha, plane and measurements .json) or a folder (then
    ``<pid>_<what>.vtp|.nii.gz|.json``). Only the patient's pseudonymous ID reaches the
    file, never a name. The file is written atomically (temporary file, then rename); it may
    not be one of the project's own files (database, arrays/), and an existing file is
    replaced only with ``force``. Returns the written path.
    """
    from laa_core.cohort.store import protected_paths
    from laa_core.io.files import atomic_write, check_output

    if what not in EXPORT_WHAT:
        raise PipelineError(f"cannot export {what!r}; choose one of {', '.join(EXPORT_WHAT)}")
    out = Path(out)
    default_suffix = {"laa": ".vtp", "atrium": ".vtp", "mask": ".nii.gz"}.get(what, ".json")
    if out.is_dir() or (not out.suffix and not out.exists()):
        out = out / f"{pid}_{what}{default_suffix}"
    with _project(project) as p:
        check_output(out, force=force, protected=protected_paths(p.root, out=out))
        if pid not in p.patient_ids():
            raise PipelineError(f"no patient {pid!r} in the project")
        if what in ("laa", "atrium"):
            mesh = p.get_mesh(pid, what)
            if mesh is None:
                raise PipelineError(f"patient {pid} has no {what} mesh yet")
            if out.suffix.lower() not in MESH_EXPORT_SUFFIXES:
                raise PipelineError(f"{out.name}: a mesh is written as {', '.join(MESH_EXPORT_SUFFIXES)}")
            try:
                atomic_write(out, lambda tmp: save_mesh(TriMesh(mesh.verts, mesh.faces), tmp))
            except MeshError as exc:
                raise PipelineError(str(exc)) from None
        elif what == "mask":
            import SimpleITK as sitk

            mask = p.get_mask(pid, "user")
            if mask is None:
                mask = p.get_mask(pid, "model")
            if mask is None:
                raise PipelineError(f"patient {pid} has no segmentation mask")
            name = out.name.lower()
            if not name.endswith((".nii.gz", ".nii", ".nrrd", ".mha", ".mhd")):
                raise PipelineError(f"{out.name}: a mask is written as .nii.gz, .nii, .nrrd or .mha")
            clean = sitk.Image(mask)
            for key in clean.GetMetaDataKeys():
                clean.EraseMetaData(key)
            atomic_write(out, lambda tmp: sitk.WriteImage(clean, str(tmp), True))
        else:
            if out.suffix.lower() != ".json":  # JSON in an .stl would be taken for a (damaged) mesh
                raise PipelineError(f"{out.name}: the {what} {'is' if what == 'plane' else 'are'} written as .json; give a .json file name")
            data = p.get_plane(pid) if what == "plane" else p.get_measurements(pid)
            if data is None:
                raise PipelineError(f"patient {pid} has no {what} yet")
            data = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in data.items()}
            data = {"patient_id": pid, **data}
            text = json.dumps(data, indent=2)
            atomic_write(out, lambda tmp: tmp.write_text(text))
    return out
