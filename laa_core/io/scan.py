"""Loading CT scans: DICOM series, NIfTI, NRRD, MetaImage, in Hounsfield units.

``load_scan(path, series_uid=None) -> Scan``. The image keeps its physical
geometry (LPS: origin, spacing, direction as SimpleITK reads them); DICOM
rescale slope/intercept are applied (HU). ``Scan.meta`` is de-identified: it
holds only modality, geometry, a cleaned series description and a pseudonymous
id (see ``laa_core.io.deid``); no name, ID, date, institution or UID reaches it.
"""
from __future__ import annotations

import gzip
import hashlib
import os
import shutil
import struct
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from laa_core.io import deid

VOLUME_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd")


class ScanError(ValueError):
    """A scan that cannot be loaded (a message the user can act on)."""


@dataclass
class Scan:
    """A loaded CT. ``image``: sitk.Image, HU (int16 or float32), 3-D, LPS physical space.
    ``meta``: de-identified dict (``modality``, ``spacing_mm``, ``size``, ``origin_mm``,
    ``direction``, ``series_description``, ``pseudonym``, ``source_format``, ``warnings``)."""

    image: sitk.Image
    meta: dict = field(default_factory=dict)


@dataclass
class SeriesInfo:
    """One DICOM series of a folder. ``uid`` is shown to choose a series; it is never stored."""

    uid: str
    description: str | None
    n_slices: int
    size: tuple          # (columns, rows, slices)
    modality: str | None
    folder: str

    def __str__(self):
        return (f"{self.uid}  {self.modality or '?'}  {self.description or '(no description)'}  "
                f"{self.size[0]}x{self.size[1]}x{self.n_slices}")


def _suffix(p: Path) -> str:
    n = p.name.lower()
    return ".nii.gz" if n.endswith(".nii.gz") else p.suffix.lower()


def _dicom_folders(folder: Path):
    """``folder`` and its sub-folders that hold files (DICOM series are often nested)."""
    for root, _dirs, files in os.walk(folder):
        if files:
            yield Path(root)


def list_dicom_series(folder: str | Path) -> list[SeriesInfo]:
    """The DICOM series in ``folder`` (searched recursively), largest first.

    Raises ``ScanError`` when the folder does not exist. An empty list means no DICOM.
    """
    import pydicom

    folder = Path(folder)
    if not folder.is_dir():
        raise ScanError(f"{folder} is not a folder")
    out = []
    for d in _dicom_folders(folder):
        try:
            uids = sitk.ImageSeriesReader.GetGDCMSeriesIDs(str(d))
        except RuntimeError:
            continue
        for uid in uids:
            files = sitk.ImageSeriesReader.GetGDCMSeriesFileNames(str(d), uid)
            try:
                ds = pydicom.dcmread(files[0], stop_before_pixels=True)
            except Exception:
                continue
            desc = deid.safe_description(ds.get("SeriesDescription"), deid.identifying_values(ds, free_text=False) +
                                         [str(ds.get("PatientName", ""))])
            out.append(SeriesInfo(uid, desc, len(files), (int(ds.get("Columns", 0)), int(ds.get("Rows", 0)),
                                  len(files)), ds.get("Modality"), str(d)))
    out.sort(key=lambda s: -s.n_slices)
    return out


def load_scan(path: str | Path, series_uid: str | None = None, salt: str | None = None) -> Scan:
    """Load a CT volume in HU.

    path : a DICOM folder (one series, or several with ``series_uid`` naming one), a DICOM
        file (its series is loaded), or a NIfTI / NRRD / MetaImage file.
    Raises ``ScanError`` for a missing path, an empty folder, unreadable or truncated files,
    several series without a choice, unevenly spaced or mixed slices, 2-D images.
    """
    path = Path(path)
    if not path.exists():
        raise ScanError(f"{path} does not exist")
    if path.is_dir():
        return _load_dicom(path, series_uid, salt)
    if _suffix(path) in VOLUME_SUFFIXES:
        try:
            img = _read_volume(path)
        except RuntimeError as exc:
            if "orthonormal" in str(exc):
                raise ScanError(f"cannot read {path.name}: its voxel grid is sheared (its NIfTI sform is not "
                                "orthogonal and there is no qform), which the reader cannot represent; import "
                                "the DICOM series instead (a gantry tilt is corrected then) or resample the "
                                "file to an orthogonal grid") from None
            raise ScanError(f"cannot read {path.name}: the file is damaged or not a {_suffix(path)} image "
                            f"({str(exc).strip().splitlines()[-1][:120]})") from None
        img = _as_hu_volume(img, path.name)
        img, sheared = unshear(img, path.name)
        meta = _geometry_meta(img)
        meta.update(source_format=_suffix(path).lstrip("."), modality=None, series_description=None,
                    pseudonym=_file_pseudonym(path, salt),
                    warnings=sheared + _nifti_sform_warnings(path) + hu_warnings(img))
        return Scan(img, meta)
    import pydicom

    if pydicom.misc.is_dicom(str(path)):
        ds = _read_header(path)
        return _load_dicom(path.parent, str(ds.get("SeriesInstanceUID", "")) or None, salt)
    raise ScanError(f"{path.name} is not a scan LAA Studio can read; use a DICOM folder or a "
                    f"{', '.join(VOLUME_SUFFIXES)} file")


def _read_volume(path: Path) -> sitk.Image:
    """``sitk.ReadImage(path)`` once the header passed :func:`_check_header` and the file holds
    every pixel byte (:func:`_check_complete`), so that a damaged header never makes SimpleITK
    allocate (and zero-fill) a volume the file does not hold. A ``x.nii.gz`` beside an ``x.nii``
    is read through a link of its own (niftilib would read ``x.nii``, another file, without a word)."""
    if _suffix(path) == ".nii.gz" and path.with_name(path.name[:-3]).exists():
        with tempfile.TemporaryDirectory(prefix="laa-scan-") as d:
            link = Path(d) / "scan.nii.gz"
            try:
                link.symlink_to(path.resolve())
            except OSError:  # no symlinks here (some Windows set-ups): a copy
                shutil.copyfile(path, link)
            return _checked_read(link, path)
    return _checked_read(path, path)


def _checked_read(source: Path, path: Path) -> sitk.Image:
    """Read ``source`` (the file ``path``, or a link to it) after checking its header."""
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(source))
    reader.ReadImageInformation()
    size, ncomp = reader.GetSize(), reader.GetNumberOfComponents()
    itemsize = sitk.GetArrayViewFromImage(sitk.Image([1] * len(size), reader.GetPixelID(), ncomp)).itemsize
    _check_header(path, size, reader.GetSpacing())
    _check_complete(path, int(np.prod(size, dtype=np.float64)) * ncomp * itemsize)
    return reader.Execute()


#: Largest voxel edge (mm) of a CT LAA Studio reads (thick-slice CT: up to about 10 mm).
MAX_SPACING_MM = 20.0
#: Largest field of view along any axis (mm): a whole-body CT is under 2 m.
MAX_EXTENT_MM = 2000.0
#: Most voxels of one volume (2048 x 2048 x 1024; a cardiac CT has about 512 x 512 x 400).
MAX_VOXELS = 2048 * 2048 * 1024


def _check_geometry(size, spacing, name: str) -> None:
    """Raise ScanError unless the voxel size ``spacing`` (mm per axis) is finite, positive and at
    most :data:`MAX_SPACING_MM`, the field of view ``size * spacing`` at most :data:`MAX_EXTENT_MM`
    per axis and the voxel count at most :data:`MAX_VOXELS` (a damaged header, or an image in
    other units: the volumes and diameters measured on it would be wrong)."""
    sp = np.asarray(spacing, dtype=float)
    shown = ", ".join(f"{v:g}" for v in sp)
    if not np.all(np.isfinite(sp)) or np.any(sp <= 0):
        raise ScanError(f"{name} has voxel size ({shown}) mm: every voxel edge must be a positive number of "
                        "mm; the header is damaged, write the file again from the original scan")
    if sp.max() > MAX_SPACING_MM:
        raise ScanError(f"{name} has voxel size ({shown}) mm: over {MAX_SPACING_MM:g} mm is not a CT (is its "
                        "voxel size in micrometres, or the header damaged?)")
    n = float(np.prod(np.asarray(size, dtype=float)))
    if n > MAX_VOXELS:
        raise ScanError(f"{name} has {' x '.join(str(int(s)) for s in size)} voxels ({n:.3g}): far more than a "
                        "CT volume; the header is damaged, write the file again from the original scan")
    extent = sp * np.asarray(size, dtype=float)
    if extent.max() > MAX_EXTENT_MM:
        raise ScanError(f"{name} covers ({', '.join(f'{v:.0f}' for v in extent)}) mm: over "
                        f"{MAX_EXTENT_MM / 1000:g} m is not a CT (is its voxel size in micrometres, or the "
                        "header damaged?)")


def _check_header(path: Path, size, spacing) -> None:
    """Check a volume file's geometry as read from its header (:func:`_check_geometry`; a negative
    voxel edge is a flipped axis, as ITK reads it). For a NIfTI, also the voxel size it stores
    (``pixdim``): where that is 0 or not a number, ITK reads the voxel edge as 1 mm without a word."""
    if _suffix(path) in (".nii", ".nii.gz"):
        opener = gzip.open if _suffix(path) == ".nii.gz" else open
        with opener(path, "rb") as fh:
            head = fh.read(348)
        for order in "<>":
            if len(head) == 348 and struct.unpack(order + "i", head[:4])[0] == 348:
                ndim = min(3, max(1, struct.unpack(order + "h", head[40:42])[0]))
                pixdim = struct.unpack(order + "7f", head[80:108])[:ndim]
                _check_geometry(size[:ndim], [abs(v) for v in pixdim], path.name)
    _check_geometry(size, [abs(v) for v in spacing], path.name)


def _check_complete(path: Path, need: int) -> None:
    """Raise ScanError when a volume file holds fewer than ``need`` bytes of pixels after its header.

    (SimpleITK reads some truncated files without complaint and pads them.)
    """
    with path.open("rb") as fh:
        head = fh.read(4096)
    if head[:2] == b"\x1f\x8b":  # gzip (.nii.gz): SimpleITK zero-fills a truncated stream
        size = check_gzip_complete(path)
        if _suffix(path) == ".nii.gz":
            with gzip.open(path, "rb") as fh:
                offset = _nifti_data_offset(fh.read(348))
        else:
            offset = 0
        if size < offset + need:
            raise ScanError(f"{path.name} is truncated: it unpacks to {size} bytes but its header describes "
                            f"{need} bytes of pixels{_after(offset)}; copy the file again")
        return
    text = head.decode("latin-1").lower()
    if _suffix(path) in (".nrrd", ".nhdr", ".mhd", ".mha") and (
            "encoding: gzip" in text or "encoding: gz" in text or "compresseddata = true" in text
            or ("datafile" in text or "data file" in text) and _suffix(path) in (".nhdr", ".mhd")):
        return  # compressed or detached data (NRRD "data file:", MetaImage "ElementDataFile"): the reader checks those
    offset = _nifti_data_offset(head) if _suffix(path) == ".nii" else 0
    if path.stat().st_size < offset + need:
        raise ScanError(f"{path.name} is truncated: it holds {path.stat().st_size} bytes but its header "
                        f"describes {need} bytes of pixels{_after(offset)}; copy the file again")


def _after(offset: int) -> str:
    return f" after {offset} bytes of header" if offset else ""


def _nifti_data_offset(head: bytes) -> int:
    """Byte offset of the voxels in a NIfTI-1 file, either byte order (its ``vox_offset``), from the
    file's first 348 bytes; 0 for any other header (then only the pixel bytes are counted)."""
    for order in "<>":
        if len(head) >= 112 and struct.unpack(order + "i", head[:4])[0] == 348:
            return max(0, int(struct.unpack(order + "f", head[108:112])[0]))
    return 0


def check_gzip_complete(path) -> int:
    """Read a gzip file to its end; returns the unpacked size in bytes.

    Raises ScanError when the stream stops early (a truncated copy) or is corrupt (bad data
    or checksum). Memory stays small (1 MiB chunks); it costs about one decompression.
    """
    path = Path(path)
    total, fed, members = 0, False, 0
    d = zlib.decompressobj(16 + zlib.MAX_WBITS)
    with path.open("rb") as fh:
        while chunk := fh.read(1 << 20):
            while chunk:
                try:
                    total += len(d.decompress(chunk))
                except zlib.error as exc:
                    raise ScanError(f"{path.name} is damaged: its compressed data is corrupt ({exc}); "
                                    "copy the file again") from None
                fed = True
                if not d.eof:
                    break
                members += 1  # one gzip member complete; another may follow (or zero padding)
                chunk = d.unused_data if d.unused_data.startswith(b"\x1f\x8b") else b""
                d = zlib.decompressobj(16 + zlib.MAX_WBITS)
                fed = False
    if fed or members == 0:
        raise ScanError(f"{path.name} is truncated: its compressed data ends early; copy the file again")
    return total


def _read_header(f):
    import pydicom

    try:
        return pydicom.dcmread(str(f), stop_before_pixels=True)
    except Exception as exc:
        raise ScanError(f"cannot read DICOM file {Path(f).name}: {exc}") from None


def _load_dicom(folder: Path, series_uid: str | None, salt) -> Scan:
    import pydicom

    series = list_dicom_series(folder)
    if not series:
        raise ScanError(f"no DICOM series found in {folder}; choose the folder that holds the CT's .dcm files")
    if series_uid is None:
        if len(series) > 1:
            listing = "\n  ".join(str(s) for s in series)
            raise ScanError(f"{folder} holds {len(series)} DICOM series; choose one with --series UID "
                            f"(series_uid= in Python):\n  {listing}")
        chosen = series[0]
    else:
        match = [s for s in series if s.uid == series_uid]
        if not match:
            raise ScanError(f"series {series_uid} is not in {folder}; the folder holds: "
                            + "; ".join(s.uid for s in series))
        chosen = match[0]
    files = list(sitk.ImageSeriesReader.GetGDCMSeriesFileNames(chosen.folder, chosen.uid))
    damaged = _damaged_files_of_series(Path(chosen.folder), chosen.uid, series)
    if damaged:
        raise ScanError(f"{len(damaged)} DICOM file(s) of the series cannot be read (first: {damaged[0].name}; "
                        "truncated or damaged), so the volume would be incomplete; copy the series again")
    headers = []
    for f in files:
        try:
            headers.append(pydicom.dcmread(f, stop_before_pixels=True))
        except Exception as exc:
            raise ScanError(f"cannot read DICOM file {Path(f).name} of the series: {exc}") from None
    _check_slices(headers, files)
    if len(files) < 2:
        raise ScanError(f"the series in {folder} has a single slice: a 3-D CT volume is needed")
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(files)
    try:
        img = reader.Execute()
    except RuntimeError as exc:
        raise ScanError(f"cannot read the DICOM series in {folder}: a file is truncated or damaged "
                        f"({str(exc).strip().splitlines()[-1][:120]})") from None
    _check_geometry(img.GetSize(), img.GetSpacing(), str(folder))
    img = _as_hu_volume(img, str(folder))
    img, sheared = unshear(_with_slice_step(img, headers), "the series", "gantry tilt")
    h = headers[0]
    ident = deid.identifying_values(h, free_text=False) + [str(h.get("PatientName", ""))]
    meta = _geometry_meta(img)
    meta.update(source_format="dicom", modality=str(h.get("Modality", "")) or None,
                series_description=deid.safe_description(h.get("SeriesDescription"), ident),
                pseudonym=deid.pseudonym(str(h.get("PatientID", "")) + "|" + str(h.get("PatientName", "")), salt),
                series_pseudonym=deid.pseudonym(chosen.uid, salt, prefix="series-"),
                n_slices=len(files), kvp=_num(h.get("KVP")), slice_thickness_mm=_num(h.get("SliceThickness")),
                convolution_kernel=deid.safe_description(str(h.get("ConvolutionKernel", "")) or None, ident),
                warnings=_modality_warnings(h) + sheared + hu_warnings(img))
    return Scan(img, meta)


def _damaged_files_of_series(folder: Path, uid: str, series: list) -> list[Path]:
    """DICOM image files in ``folder`` that the series reader left out: unreadable ones (GDCM
    drops them silently, and a dropped first or last slice leaves an evenly spaced, shorter
    volume), and readable ones of series ``uid`` (or whose series UID was lost) that were skipped.
    ``series``: the :class:`SeriesInfo` list of the folder's parent search."""
    import pydicom

    # GDCM lists slices that lost their series UID as a series of their own ('' UID): they are
    # not "used" by any series, so a slice of the chosen series that lost its UID is found below
    listed = {s.uid for s in series if Path(s.folder) == folder and s.uid}
    used = {Path(f).resolve() for u in listed for f in sitk.ImageSeriesReader.GetGDCMSeriesFileNames(str(folder), u)}
    bad = []
    for f in sorted(folder.iterdir()):
        if not f.is_file() or f.resolve() in used or f.name.upper() == "DICOMDIR":
            continue
        try:
            if not pydicom.misc.is_dicom(str(f)):
                continue
            ds = pydicom.dcmread(str(f))
            sop = ds.get("SOPClassUID") or getattr(ds, "file_meta", {}).get("MediaStorageSOPClassUID")
            sop = pydicom.uid.UID(str(sop or ""))
            if sop.is_valid and sop.name != str(sop) and "Image" not in sop.name:
                continue  # a known non-image object (a structured report, a dose summary): not a slice
            ds.pixel_array  # noqa: B018 - fails on a slice cut before or inside its pixels
        except Exception:  # noqa: BLE001 - a DICOM image file that cannot be parsed is damaged
            bad.append(f)
            continue
        if str(ds.get("SeriesInstanceUID", "") or "") in ("", uid) or ds.get("SeriesInstanceUID") not in listed:
            bad.append(f)
    return bad


def _num(v):
    try:
        return float(v) if v not in (None, "") else None
    except (TypeError, ValueError):
        return None


def _valid_spacing(v) -> bool:
    """True for a DICOM PixelSpacing of two finite numbers > 0 (mm)."""
    try:
        return v is not None and len(v) == 2 and all(np.isfinite(float(x)) and float(x) > 0 for x in v)
    except (TypeError, ValueError):
        return False


def _valid_position(v) -> bool:
    """True for a DICOM ImagePositionPatient of three finite numbers (mm)."""
    try:
        return v is not None and len(v) == 3 and all(np.isfinite(float(x)) for x in v)
    except (TypeError, ValueError):
        return False


def _check_slices(headers, files):
    """Raise ScanError for mixed slice sizes/orientations or unevenly spaced slices."""
    sizes = {(int(h.get("Rows", 0)), int(h.get("Columns", 0))) for h in headers}
    if len(sizes) > 1:
        raise ScanError(f"the series mixes slice sizes {sorted(sizes)}: it is not one volume; "
                        "export the CT as one series")
    ori = {tuple(np.round(np.asarray(h.get("ImageOrientationPatient", [1, 0, 0, 0, 1, 0]), float), 3))
           for h in headers}
    if len(ori) > 1:
        raise ScanError("the series mixes slice orientations: it is not one volume (a localiser or "
                        "reformat is mixed in); export the CT as one series")
    # Without these GDCM reads 1 mm voxels and guesses the slice order without a word.
    n_bad = sum(1 for h in headers if not _valid_spacing(h.get("PixelSpacing")))
    if n_bad:
        raise ScanError(f"{n_bad} of {len(headers)} slices give no valid pixel spacing (PixelSpacing missing, "
                        "0 or not a number): the voxel size is unknown; export the CT again from the scanner "
                        "or PACS")
    pos = [h.get("ImagePositionPatient") for h in headers]
    n_bad = sum(1 for p in pos if not _valid_position(p))
    if len(headers) >= 2 and n_bad:
        raise ScanError(f"{n_bad} of {len(headers)} slices have no position (ImagePositionPatient): their "
                        "order and spacing are unknown; export the CT again from the scanner or PACS")
    if len(headers) >= 3 and all(p is not None for p in pos):
        o = np.asarray(next(iter(ori)), float)
        n = np.cross(o[:3], o[3:])
        z = np.sort(np.asarray(pos, float) @ n)
        dz = np.diff(z)
        if np.any(dz < 1e-3):
            raise ScanError("the series has two slices at the same position (two series mixed, or "
                            "duplicated files); keep one copy of each slice")
        if dz.max() > 1.5 * np.median(dz):
            raise ScanError(f"the slices are unevenly spaced (gaps up to {dz.max():.2f} mm, usually "
                            f"{np.median(dz):.2f} mm): slices are missing from the series")


#: Axes of a voxel grid further from orthogonal than this (largest |cos| between two of them,
#: about 0.06 deg) are sheared: the volume is resampled onto an orthogonal grid (:func:`unshear`).
MAX_AXIS_COS = 1e-3


def _with_slice_step(img: sitk.Image, headers) -> sitk.Image:
    """``img`` (read from the DICOM slices whose ``headers`` are in its slice order) with its
    third axis along the slices' true step. GDCM stacks the slices along the normal of their
    orientation, at the distance between positions: for a gantry-tilted series, whose positions
    drift within the slice plane, that stretches and un-shears the volume without a word."""
    if len(headers) < 2:
        return img
    try:
        pos = np.asarray([[float(v) for v in h.get("ImagePositionPatient")] for h in headers])
    except (TypeError, ValueError):
        return img
    step = (pos[-1] - pos[0]) / (len(pos) - 1)
    length = float(np.linalg.norm(step))
    d = np.asarray(img.GetDirection(), float).reshape(3, 3)
    if length <= 0 or abs(float(step @ d[:, 2])) / length > 1.0 - MAX_AXIS_COS ** 2 / 2:
        return img
    out = sitk.Image(img)
    d[:, 2] = step / length
    out.SetDirection(d.ravel().tolist())
    sp = list(img.GetSpacing())
    out.SetSpacing(sp[:2] + [length])
    out.SetOrigin(pos[0].tolist())
    return out


def unshear(img: sitk.Image, name: str, cause: str = "sheared voxel grid") -> tuple[sitk.Image, list[str]]:
    """``(img, [])`` when the axes of ``img`` are orthogonal; else the volume resampled (linear,
    outside: its lowest value) onto an orthogonal grid of the same in-plane voxel size that
    covers it, and a warning naming the shear's angle. The segmenter, the slice views and the
    store take a grid as orthogonal (``cause``: "gantry tilt" for a DICOM series)."""
    import itertools

    d = np.asarray(img.GetDirection(), float).reshape(3, 3)
    d = d / np.linalg.norm(d, axis=0)
    gram = d.T @ d
    if np.max(np.abs(gram - np.eye(3))) <= MAX_AXIS_COS:
        return img, []
    r = d[:, 0]
    c = d[:, 1] - (d[:, 1] @ r) * r
    c /= np.linalg.norm(c)
    w = np.cross(r, c)
    if w @ d[:, 2] < 0:
        w = -w
    frame = np.column_stack([r, c, w])
    angle = float(np.degrees(np.arccos(np.clip(abs(d[:, 2] @ w), 0.0, 1.0))))
    sp = np.asarray(img.GetSpacing(), float)
    spacing = [sp[0], sp[1] * abs(d[:, 1] @ c), sp[2] * abs(d[:, 2] @ w)]
    size = img.GetSize()
    corners = np.array([img.TransformContinuousIndexToPhysicalPoint([float(i) for i in idx])
                        for idx in itertools.product(*[(0, n - 1) for n in size])])
    origin = np.asarray(img.GetOrigin(), float)
    local = (corners - origin) @ frame
    lo, hi = local.min(axis=0), local.max(axis=0)
    new_size = [int(n) for n in np.floor((hi - lo) / spacing + 1e-6).astype(int) + 1]
    _check_geometry(new_size, spacing, name)
    mm = sitk.MinimumMaximumImageFilter()
    mm.Execute(img)
    out = sitk.Resample(img, new_size, sitk.Transform(), sitk.sitkLinear, (origin + frame @ lo).tolist(),
                        spacing, frame.ravel().tolist(), float(mm.GetMinimum()), img.GetPixelID())
    what = f"a gantry tilt of {angle:.1f} deg" if cause == "gantry tilt" else f"a voxel grid sheared by {angle:.1f} deg"
    return out, [f"{name} has {what}: it was resampled onto an orthogonal grid ({' x '.join(map(str, new_size))} "
                 f"voxels of {' x '.join(f'{v:.2f}' for v in spacing)} mm, linear interpolation)"]


def _nifti_sform_warnings(path: Path) -> list[str]:
    """A NIfTI whose sform is sheared but that has a qform too is read through its qform (ITK):
    the volume's geometry then lacks the shear. Say so."""
    if _suffix(path) not in (".nii", ".nii.gz"):
        return []
    opener = gzip.open if _suffix(path) == ".nii.gz" else open
    try:
        with opener(path, "rb") as fh:
            head = fh.read(348)
    except OSError:
        return []
    for order in "<>":
        if len(head) == 348 and struct.unpack(order + "i", head[:4])[0] == 348:
            qcode, scode = struct.unpack(order + "hh", head[252:256])
            if scode <= 0 or qcode <= 0:
                return []
            m = np.asarray(struct.unpack(order + "12f", head[280:328]), float).reshape(3, 4)[:, :3]
            norms = np.linalg.norm(m, axis=0)
            if not np.all(norms > 0):
                return []
            m = m / norms
            if np.max(np.abs(m.T @ m - np.eye(3))) > MAX_AXIS_COS:
                return [f"{path.name} has a sheared sform (e.g. a gantry-tilted CT converted without "
                        "correction); it was read through its qform, which has no shear, so its geometry may "
                        "be off: import the DICOM series instead (a gantry tilt is corrected then)"]
    return []


def _as_hu_volume(img: sitk.Image, name: str) -> sitk.Image:
    """Check ``img`` is a 3-D scalar volume; return it as int16 (integral HU) or float32."""
    if img.GetNumberOfComponentsPerPixel() != 1:
        raise ScanError(f"{name} is a colour/vector image; a CT in Hounsfield units is needed")
    if img.GetDimension() == 4 and img.GetSize()[3] == 1:
        img = img[:, :, :, 0]
    if img.GetDimension() != 3:
        raise ScanError(f"{name} is a {img.GetDimension()}-D image; a 3-D CT volume is needed")
    if min(img.GetSize()) < 2:
        raise ScanError(f"{name} has size {img.GetSize()}: a single slice (2-D image); a 3-D CT volume is needed")
    pid = img.GetPixelID()
    if pid in (sitk.sitkFloat32, sitk.sitkFloat64):
        # A NaN voxel spreads through the network's convolutions: the whole segmentation came out empty.
        arr = sitk.GetArrayViewFromImage(img)
        n_bad = sum(int(np.count_nonzero(~np.isfinite(arr[k]))) for k in range(arr.shape[0]))
        if n_bad:
            raise ScanError(f"{name} has {n_bad} voxels that are NaN or infinite (of {arr.size}): the file is "
                            "damaged, or marks voxels outside the field of view that way; write them as -1000 "
                            "HU (air) and import again")
        return sitk.Cast(img, sitk.sitkFloat32) if pid == sitk.sitkFloat64 else img
    if pid == sitk.sitkInt16:
        return img
    mm = sitk.MinimumMaximumImageFilter()
    mm.Execute(img)
    if mm.GetMinimum() >= -32768 and mm.GetMaximum() <= 32767:
        return sitk.Cast(img, sitk.sitkInt16)
    return sitk.Cast(img, sitk.sitkFloat32)


def _geometry_meta(img: sitk.Image) -> dict:
    return {"spacing_mm": [round(float(s), 6) for s in img.GetSpacing()], "size": list(img.GetSize()),
            "origin_mm": [round(float(o), 4) for o in img.GetOrigin()],
            "direction": [round(float(d), 6) for d in img.GetDirection()],
            "pixel_type": img.GetPixelIDTypeAsString()}


def _modality_warnings(h) -> list[str]:
    """A warning when the DICOM header names a modality other than CT (an MR, PET or secondary
    capture: the segmenter and the HU checks assume a contrast CT)."""
    modality = str(h.get("Modality", "") or "").strip().upper()
    if modality and modality != "CT":
        return [f"the series is modality {modality}, not CT: LAA Studio segments contrast CT in Hounsfield units"]
    return []


#: Intensities a CT in HU stays within (air -1024 and padding to -3024; dense metal ~30000).
HU_RANGE = (-10000.0, 40000.0)


def hu_warnings(img: sitk.Image) -> list[str]:
    """The warnings of a scan (``sitk.Image``) whose intensities do not look like a contrast CT in
    Hounsfield units (the ones its import gives; empty for a CT)."""
    mm = sitk.MinimumMaximumImageFilter()
    mm.Execute(img)
    w = []
    lo, hi = mm.GetMinimum(), mm.GetMaximum()
    if lo < HU_RANGE[0] or hi > HU_RANGE[1]:
        w.append(f"intensities {lo:.4g}..{hi:.4g} lie far outside Hounsfield units (a CT: about -1024 to 3071, "
                 f"extended-range metal under {HU_RANGE[1]:.0f}): the file may hold another quantity or be scaled")
    elif lo > -500 or hi < 150:
        w.append(f"intensities {mm.GetMinimum():.0f}..{mm.GetMaximum():.0f} do not look like a contrast CT "
                 "in Hounsfield units (air about -1000, contrast blood 250-500)")
    return w


def _file_pseudonym(path: Path, salt) -> str:
    """Pseudonym from the file's content (never its name, which may hold a patient's name)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        h.update(fh.read(1 << 20))
    return deid.pseudonym(h.hexdigest(), salt)


def write_dicom_series(image: sitk.Image, folder: str | Path, *, series_description: str = "CT",
                       patient: dict | None = None, slope: float = 1.0, intercept: float = -1024.0,
                       series_uid: str | None = None, study_uid: str | None = None) -> list[Path]:
    """Write ``image`` (HU, 3-D) as a CT DICOM series (one file per slice) into ``folder``.

    Stored values are ``(HU - intercept) / slope`` as uint16 with RescaleSlope/Intercept set.
    ``patient``: extra header fields (e.g. ``{"PatientName": "Doe^Jane"}``), for tests and demos.
    Returns the file paths. Geometry (origin, spacing, direction) is written as
    ImagePositionPatient / PixelSpacing / ImageOrientationPatient.
    """
    import pydicom
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    arr = sitk.GetArrayFromImage(image).astype(np.float64)
    stored = np.rint((arr - intercept) / slope)
    if stored.min() < 0 or stored.max() > 65535:
        raise ScanError("values do not fit uint16 with this slope/intercept")
    stored = stored.astype(np.uint16)
    D = np.array(image.GetDirection()).reshape(3, 3)
    sp = np.array(image.GetSpacing())
    o = np.array(image.GetOrigin())
    series_uid = series_uid or generate_uid()
    study_uid = study_uid or generate_uid()
    for_uid = generate_uid()
    paths = []
    for k in range(stored.shape[0]):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        p = folder / f"slice_{k:04d}.dcm"
        ds = FileDataset(str(p), {}, file_meta=meta, preamble=b"\0" * 128)
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.Modality = "CT"
        ds.SeriesInstanceUID = series_uid
        ds.StudyInstanceUID = study_uid
        ds.FrameOfReferenceUID = for_uid
        ds.SeriesDescription = series_description
        ds.InstanceNumber = k + 1
        ds.ImagePositionPatient = [f"{v:.6f}" for v in o + D @ (np.array([0, 0, k]) * sp)]
        ds.ImageOrientationPatient = [f"{v:.6f}" for v in np.concatenate([D[:, 0], D[:, 1]])]
        ds.PixelSpacing = [f"{sp[1]:.6f}", f"{sp[0]:.6f}"]
        ds.SliceThickness = f"{sp[2]:.6f}"
        ds.Rows, ds.Columns = stored.shape[1], stored.shape[2]
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        ds.RescaleSlope = f"{slope:g}"
        ds.RescaleIntercept = f"{intercept:g}"
        ds.RescaleType = "HU"
        for key, val in (patient or {}).items():
            setattr(ds, key, val)
        ds.PixelData = stored[k].tobytes()
        ds.save_as(str(p), enforce_file_format=True)
        paths.append(p)
    _ = pydicom  # imported for its side effects on FileDataset
    return paths
