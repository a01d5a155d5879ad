"""Loading scans, the promises one at a time: which files load and which are refused, the pixel type
of the HU volume, the de-identified meta, the slice checks' limits, the gzip check.

Written against the surviving mutants of benchmarks/mutation_score.py (io/scan.py); each test
states the behaviour, not the code's wording.
"""
from __future__ import annotations

import gzip
import shutil

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from tests.core.test_scan_io import _volume

from laa_core.io import deid
from laa_core.io.scan import (ScanError, check_gzip_complete, list_dicom_series, load_scan,
                              write_dicom_series)


def _ct(size=(12, 10, 6), lo=-1000, hi=1500, seed=0, dtype=np.int16):
    arr = np.random.default_rng(seed).integers(lo, hi, size=size[::-1]).astype(dtype)
    arr.flat[0], arr.flat[1] = lo, hi - 1                       # the range is reached exactly
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing((0.8, 0.8, 1.0))
    return img


def _arr(scan):
    return sitk.GetArrayFromImage(scan.image)


# ------------------------------------------------------------------------------ volume files
@pytest.mark.parametrize("name, compress", [("a.nii", False), ("a.nii.gz", True), ("a.nrrd", False),
                                            ("a.nrrd", True), ("a.nhdr", False), ("a.nhdr", True),
                                            ("a.mha", False), ("a.mha", True), ("a.mhd", False),
                                            ("a.mhd", True)])
def test_every_volume_format_loads_whole_raw_compressed_or_detached(tmp_path, name, compress):
    """A complete file of each format loads with its voxels (an uncompressed detached .nhdr header
    was refused as 'truncated' until this test: the size check read the header, not the data file).
    The volume compresses well (air, tissue, a contrast-filled box), so a compressed file is much
    smaller than its pixels and must not be taken for a truncated one."""
    arr = np.full((6, 10, 12), -1000, np.int16)
    arr[1:5, 2:8, 2:10] = 40
    arr[2:4, 4:6, 4:8] = 350
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing((0.8, 0.8, 1.0))
    path = tmp_path / name
    sitk.WriteImage(img, str(path), compress)
    scan = load_scan(path)
    np.testing.assert_array_equal(_arr(scan), sitk.GetArrayFromImage(img))
    assert scan.meta["source_format"] == name.split(".", 1)[1]
    assert scan.meta["modality"] is None and scan.meta["series_description"] is None
    assert scan.meta["size"] == [12, 10, 6] and scan.meta["spacing_mm"] == [0.8, 0.8, 1.0]


def test_a_nii_gz_beside_a_nii_of_the_same_name_loads_its_own_voxels(tmp_path, monkeypatch):
    """niftilib, asked for x.nii.gz, reads x.nii when both are in the folder (an export and its
    uncompressed copy, or two scans): the scan loaded must be the file that was named."""
    gz, raw = _ct(seed=1), _ct(seed=2)
    sitk.WriteImage(gz, str(tmp_path / "x.nii.gz"), True)
    sitk.WriteImage(raw, str(tmp_path / "x.nii"), False)
    np.testing.assert_array_equal(_arr(load_scan(tmp_path / "x.nii.gz")), sitk.GetArrayFromImage(gz))
    np.testing.assert_array_equal(_arr(load_scan(tmp_path / "x.nii")), sitk.GetArrayFromImage(raw))
    assert load_scan(tmp_path / "x.nii.gz").meta["source_format"] == "nii.gz"
    # where links cannot be made, a copy is read
    import pathlib

    def no_links(self, target):
        raise OSError("symlinks not supported here")

    monkeypatch.setattr(pathlib.Path, "symlink_to", no_links)
    np.testing.assert_array_equal(_arr(load_scan(tmp_path / "x.nii.gz")), sitk.GetArrayFromImage(gz))


def test_upper_case_suffixes_are_recognised(tmp_path):
    img = _ct()
    sitk.WriteImage(img, str(tmp_path / "a.nii.gz"), True)
    (tmp_path / "a.nii.gz").rename(tmp_path / "SCAN.NII.GZ")
    scan = load_scan(tmp_path / "SCAN.NII.GZ")
    assert scan.meta["source_format"] == "nii.gz"
    # an upper-case name is still checked for truncation (the gzip stream read to its end)
    data = (tmp_path / "SCAN.NII.GZ").read_bytes()
    (tmp_path / "CUT.NII.GZ").write_bytes(data[: len(data) // 2])
    with pytest.raises(ScanError, match="CUT.NII.GZ is truncated"):
        load_scan(tmp_path / "CUT.NII.GZ")


@pytest.mark.parametrize("name", ["t.nrrd", "t.mha", "t.nii"])
def test_an_uncompressed_file_one_byte_short_is_refused_and_a_whole_one_is_not(tmp_path, name):
    """(The NRRD and MetaImage readers notice a short file themselves; the NIfTI reader pads it.)"""
    img = _ct()
    sitk.WriteImage(img, str(tmp_path / name), False)
    load_scan(tmp_path / name)                                  # exactly its pixels: fine
    data = (tmp_path / name).read_bytes()
    (tmp_path / name).write_bytes(data[:-1])
    with pytest.raises(ScanError, match=f"{name} is truncated|cannot read {name}: the file is damaged"):
        load_scan(tmp_path / name)


#: the NIfTI-1 header (348 bytes, nifti1.h): ... vox_offset is the 31st field (byte 108)
_NIFTI1 = "i10s18sihcc8h3fhhhh8ffffhcc4f2i80s24shh6f4f4f4f16s4s"


def _nifti1(arr, order="<", vox_offset=352):
    """A NIfTI-1 file of int16 ``arr`` (z, y, x) with the given byte order and voxel offset, from
    SimpleITK's own header (re-packed; the bytes between the header and the voxels are zero)."""
    import struct
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        sitk.WriteImage(sitk.GetImageFromArray(arr), str(Path(d) / "a.nii"))
        raw = (Path(d) / "a.nii").read_bytes()
    fields = list(struct.unpack("<" + _NIFTI1, raw[:348]))
    fields[30] = float(vox_offset)
    head = struct.pack(order + _NIFTI1, *fields)
    return head + bytes(vox_offset - 348) + arr.astype(order + "i2").tobytes()


@pytest.mark.parametrize("order, vox_offset", [("<", 352), (">", 352), ("<", 416), (">", 480)])
def test_a_nifti_short_by_one_byte_is_refused_whatever_its_byte_order_and_header_size(tmp_path, order,
                                                                                      vox_offset):
    """The voxels start at the header's vox_offset (352 bytes or more): the size check counts it in
    either byte order, for .nii and .nii.gz."""
    arr = np.random.default_rng(0).integers(-1000, 1500, size=(6, 10, 12)).astype(np.int16)
    data = _nifti1(arr, order, vox_offset)
    for name, pack in (("v.nii", lambda b: b), ("w.nii.gz", gzip.compress)):   # (niftilib reads v.nii for v.nii.gz)
        (tmp_path / name).write_bytes(pack(data))
        np.testing.assert_array_equal(_arr(load_scan(tmp_path / name)), arr)
        (tmp_path / name).write_bytes(pack(data[:-1]))
        with pytest.raises(ScanError, match=f"{name} is truncated: .* after {vox_offset} bytes of header"):
            load_scan(tmp_path / name)


def test_a_damaged_volume_and_an_unknown_file_are_one_clear_error(tmp_path):
    (tmp_path / "junk.nrrd").write_bytes(b"NRRD0004\ntype: banana\n\n")
    with pytest.raises(ScanError, match="cannot read junk.nrrd: the file is damaged or not a .nrrd image"):
        load_scan(tmp_path / "junk.nrrd")
    (tmp_path / "notes.csv").write_text("a,b\n")
    with pytest.raises(ScanError, match="notes.csv is not a scan LAA Studio can read"):
        load_scan(tmp_path / "notes.csv")


def test_the_pseudonym_of_a_file_comes_from_its_content_not_its_name(tmp_path):
    sitk.WriteImage(_ct(seed=1), str(tmp_path / "Doe_Jane.nii.gz"), True)
    shutil.copy(tmp_path / "Doe_Jane.nii.gz", tmp_path / "other.nii.gz")
    sitk.WriteImage(_ct(seed=2), str(tmp_path / "third.nii.gz"), True)
    a = load_scan(tmp_path / "Doe_Jane.nii.gz", salt="s")
    assert a.meta["pseudonym"] == load_scan(tmp_path / "other.nii.gz", salt="s").meta["pseudonym"]
    assert a.meta["pseudonym"] != load_scan(tmp_path / "third.nii.gz", salt="s").meta["pseudonym"]
    assert a.meta["pseudonym"] != load_scan(tmp_path / "other.nii.gz", salt="t").meta["pseudonym"]
    assert a.meta["pseudonym"].startswith("anon-") and "doe" not in str(a.meta).lower()


# ------------------------------------------------------------------------------ HU volumes
@pytest.mark.parametrize("dtype, lo, hi, want", [
    (np.int16, -1000, 1500, sitk.sitkInt16),
    (np.uint8, 0, 200, sitk.sitkInt16),
    (np.uint16, 0, 32768, sitk.sitkInt16),                      # max 32767: fits int16
    (np.uint16, 0, 32769, sitk.sitkFloat32),                    # max 32768: does not
    (np.int32, -32768, 3000, sitk.sitkInt16),                   # min -32768: fits
    (np.int32, -32769, 3000, sitk.sitkFloat32),                 # one below: does not
    (np.float32, -1000, 1500, sitk.sitkFloat32),
    (np.float64, -1000, 1500, sitk.sitkFloat32),
])
def test_the_hu_volume_is_int16_when_the_values_fit_else_float32_and_keeps_them(tmp_path, dtype, lo, hi, want):
    img = _ct(lo=lo, hi=hi, dtype=dtype)
    sitk.WriteImage(img, str(tmp_path / "v.nrrd"))
    scan = load_scan(tmp_path / "v.nrrd")
    assert scan.image.GetPixelID() == want
    np.testing.assert_array_equal(_arr(scan).astype(np.float64), sitk.GetArrayFromImage(img).astype(np.float64))


def test_images_that_are_not_one_3d_volume_are_refused(tmp_path):
    rgb = sitk.Compose([_ct(), _ct(seed=1), _ct(seed=2)])
    sitk.WriteImage(rgb, str(tmp_path / "rgb.nrrd"))
    with pytest.raises(ScanError, match="colour/vector image"):
        load_scan(tmp_path / "rgb.nrrd")
    arr = np.random.default_rng(0).integers(-1000, 1500, size=(1, 6, 10, 12)).astype(np.int16)
    for suffix in (".nii", ".nrrd"):
        sitk.WriteImage(sitk.GetImageFromArray(arr, isVector=False), str(tmp_path / f"t1{suffix}"))  # one time point
        one = load_scan(tmp_path / f"t1{suffix}")
        assert one.image.GetSize() == (12, 10, 6)
        np.testing.assert_array_equal(_arr(one), arr[0])
        sitk.WriteImage(sitk.GetImageFromArray(np.concatenate([arr, arr]), isVector=False),
                        str(tmp_path / f"t2{suffix}"))                                               # two
        with pytest.raises(ScanError, match=f"t2{suffix} is a 4-D image"):
            load_scan(tmp_path / f"t2{suffix}")
    for size in ((12, 10, 1), (1, 10, 6), (12, 1, 6)):
        sitk.WriteImage(_ct(size=size), str(tmp_path / "thin.nrrd"))
        with pytest.raises(ScanError, match="single slice"):
            load_scan(tmp_path / "thin.nrrd")
    sitk.WriteImage(_ct(size=(2, 2, 2)), str(tmp_path / "tiny.nrrd"))           # 2 voxels a side: a volume
    assert load_scan(tmp_path / "tiny.nrrd").image.GetSize() == (2, 2, 2)


@pytest.mark.parametrize("lo, hi, warned", [(-1000, 1500, False), (-500, 151, False), (-499, 1500, True),
                                            (-1000, 150, True), (0, 100, True)])
def test_intensities_that_are_not_contrast_ct_hu_are_warned_about(tmp_path, lo, hi, warned):
    """The limits: air (about -1000 HU) must be below -500 somewhere, and contrast blood (250-500 HU)
    above 150; hi is exclusive (the largest value is hi - 1)."""
    sitk.WriteImage(_ct(lo=lo, hi=hi), str(tmp_path / "w.nrrd"))
    w = load_scan(tmp_path / "w.nrrd").meta["warnings"]
    assert bool(w) == warned
    if warned:
        assert f"intensities {lo}..{hi - 1} do not look like a contrast CT" in w[0]


# ------------------------------------------------------------------------------ gzip
def test_check_gzip_complete_reads_every_member_and_refuses_a_cut_or_corrupt_stream(tmp_path):
    rng = np.random.default_rng(0)
    big = rng.bytes(1_500_000)                                  # spans two 1 MiB reads, incompressible
    small = b"x" * 1000
    p = tmp_path / "a.gz"
    p.write_bytes(gzip.compress(big))
    assert check_gzip_complete(p) == len(big)
    p.write_bytes(gzip.compress(big) + gzip.compress(small))   # two members (e.g. a concatenated copy)
    assert check_gzip_complete(p) == len(big) + len(small)
    p.write_bytes(gzip.compress(small) + b"\0" * 512)            # zero padding after the stream
    assert check_gzip_complete(p) == len(small)
    for cut in (gzip.compress(big)[:-4], gzip.compress(small) + gzip.compress(big)[:700_000], b""):
        p.write_bytes(cut)
        with pytest.raises(ScanError, match="a.gz is truncated"):
            check_gzip_complete(p)
    data = bytearray(gzip.compress(small * 50))
    data[20:40] = b"\xff" * 20
    p.write_bytes(bytes(data))
    with pytest.raises(ScanError, match="a.gz is damaged"):
        check_gzip_complete(p)


# ------------------------------------------------------------------------------ DICOM
def test_list_dicom_series_finds_nested_series_largest_first(tmp_path):
    write_dicom_series(_ct(size=(12, 10, 4)), tmp_path / "study" / "a", series_description="Calcium Doe")
    write_dicom_series(_ct(size=(8, 6, 7)), tmp_path / "study" / "deeper" / "b", series_description="CTA",
                       patient={"PatientName": "Doe^Jane"})
    (tmp_path / "study" / "readme.txt").write_text("not DICOM")
    series = list_dicom_series(tmp_path / "study")
    assert [s.n_slices for s in series] == [7, 4]
    b, a = series
    assert b.size == (8, 6, 7) and b.modality == "CT" and b.description == "CTA"
    assert b.folder == str(tmp_path / "study" / "deeper" / "b")
    assert a.size == (12, 10, 4)
    text = str(b)
    assert b.uid in text and "CT" in text and "8x6x7" in text
    assert list_dicom_series(tmp_path / "study" / "deeper" / "b")[0].uid == b.uid
    (tmp_path / "empty").mkdir()
    assert list_dicom_series(tmp_path / "empty") == []
    with pytest.raises(ScanError, match="is not a folder"):
        list_dicom_series(tmp_path / "study" / "readme.txt")


def test_the_series_list_shows_descriptions_without_the_patients_name(tmp_path):
    """The list a user chooses a series from (and the 'choose one' error, which reaches the log)
    carries the description cleaned of the header's identities."""
    for sub, desc in (("a", "CTA Marchetti Ottavia 0.6"), ("b", "Calcium MRN-55019873")):
        write_dicom_series(_ct(size=(8, 6, 4 if sub == "a" else 3)), tmp_path / "study" / sub,
                           series_description=desc,
                           patient={"PatientName": "Marchetti^Ottavia", "PatientID": "MRN-55019873"})
    series = list_dicom_series(tmp_path / "study")
    assert [s.description for s in series] == ["CTA 0.6", "Calcium"]
    with pytest.raises(ScanError, match="2 DICOM series") as ei:
        load_scan(tmp_path / "study")
    assert "Marchetti" not in str(ei.value) and "55019873" not in str(ei.value)


def test_orientation_noise_below_a_thousandth_is_one_orientation(tmp_path):
    """Direction cosines are rounded to 3 decimals before slices are compared: scanner round-off
    (here 3e-4) is not a reformat mixed in."""
    files = write_dicom_series(_ct(size=(8, 6, 5)), tmp_path / "n")
    _move(files[2], ImageOrientationPatient=["0.9997", "0.0", "0.0", "0.0", "1.0", "0.0"])
    assert load_scan(tmp_path / "n").image.GetSize() == (8, 6, 5)


def test_a_dicom_file_loads_its_own_series_from_a_shared_folder(tmp_path):
    fa = write_dicom_series(_ct(size=(12, 10, 4)), tmp_path / "mixed", series_description="A")
    for f in fa:
        f.rename(f.with_name("a_" + f.name))
    fb = write_dicom_series(_ct(size=(8, 6, 5), seed=3), tmp_path / "mixed", series_description="B")
    scan = load_scan(fb[2], salt="s")
    assert scan.image.GetSize() == (8, 6, 5) and scan.meta["series_description"] == "B"
    a_uid_b = pydicom.dcmread(fb[0]).SeriesInstanceUID          # the same pseudonyms as from the folder
    assert scan.meta == load_scan(tmp_path / "mixed", series_uid=a_uid_b, salt="s").meta
    a_uid = pydicom.dcmread(tmp_path / "mixed" / ("a_" + fa[0].name)).SeriesInstanceUID
    assert load_scan(tmp_path / "mixed", series_uid=a_uid).image.GetSize() == (12, 10, 4)


def test_the_dicom_meta_holds_the_acquisition_and_no_identity(tmp_path):
    patient = {"PatientName": "Doe^Jane", "PatientID": "MRN-1", "KVP": "120", "ConvolutionKernel": "B26f Doe"}
    write_dicom_series(_ct(size=(8, 6, 5)), tmp_path / "d", series_description="CTA Doe 0.6", patient=patient)
    uid = pydicom.dcmread(sorted((tmp_path / "d").iterdir())[0]).SeriesInstanceUID
    m = load_scan(tmp_path / "d", salt="s").meta
    assert m["source_format"] == "dicom" and m["modality"] == "CT" and m["n_slices"] == 5
    assert m["kvp"] == 120.0 and m["slice_thickness_mm"] == 1.0
    assert m["convolution_kernel"] == "B26f" and m["series_description"] == "CTA 0.6"
    assert m["pseudonym"] == deid.pseudonym("MRN-1|Doe^Jane", "s")
    assert m["series_pseudonym"] == deid.pseudonym(uid, "s", prefix="series-")
    assert m["warnings"] == [] and uid not in str(m) and "doe" not in str(m).lower()
    # absent or unreadable numbers are None, not an error
    write_dicom_series(_ct(size=(8, 6, 5)), tmp_path / "e", patient={"KVP": ""})
    m = load_scan(tmp_path / "e").meta
    assert m["kvp"] is None and m["convolution_kernel"] is None


def _move(f, dz=None, **fields):
    ds = pydicom.dcmread(f)
    if dz is not None:
        p = [float(v) for v in ds.ImagePositionPatient]
        ds.ImagePositionPatient = [f"{p[0]:.6f}", f"{p[1]:.6f}", f"{p[2] + dz:.6f}"]
    for k, v in fields.items():
        setattr(ds, k, v)
    ds.save_as(f)


@pytest.mark.parametrize("shift, refused", [(0.45, False), (0.55, True)])
def test_a_gap_over_one_and_a_half_slices_is_refused(tmp_path, shift, refused):
    """Slices 1 mm apart; the last one moved away: a gap of 1.45 mm is a loose series, 1.55 mm is a
    missing slice's worth (the limit is 1.5 x the median spacing)."""
    files = write_dicom_series(_ct(size=(8, 6, 6)), tmp_path / "g")
    _move(files[-1], dz=shift)
    if refused:
        with pytest.raises(ScanError, match="unevenly spaced .gaps up to 1.55 mm, usually 1.00 mm"):
            load_scan(tmp_path / "g")
    else:
        assert load_scan(tmp_path / "g").image.GetSize() == (8, 6, 6)


def test_slice_checks_refuse_duplicates_mixed_sizes_and_mixed_orientations(tmp_path):
    files = write_dicom_series(_ct(size=(8, 6, 3)), tmp_path / "dup")            # three slices, two at one place
    _move(files[2], dz=-1.0)
    with pytest.raises(ScanError, match="two slices at the same position"):
        load_scan(tmp_path / "dup")
    files = write_dicom_series(_ct(size=(8, 6, 6)), tmp_path / "ori")
    _move(files[3], ImageOrientationPatient=["1", "0", "0", "0", "0.8", "0.6"])
    with pytest.raises(ScanError, match="mixes slice orientations"):
        load_scan(tmp_path / "ori")
    files = write_dicom_series(_ct(size=(8, 6, 6)), tmp_path / "size")
    uid = pydicom.dcmread(files[0]).SeriesInstanceUID
    other = write_dicom_series(_ct(size=(9, 6, 1)), tmp_path / "tmp", series_uid=uid)[0]
    _move(other, dz=6.0)
    other.rename(tmp_path / "size" / "extra.dcm")
    with pytest.raises(ScanError, match=r"mixes slice sizes \[\(6, 8\), \(6, 9\)\]"):
        load_scan(tmp_path / "size")
    one = write_dicom_series(_ct(size=(8, 6, 2)), tmp_path / "one")
    assert load_scan(tmp_path / "one").image.GetSize() == (8, 6, 2)          # two slices: a volume
    one[1].unlink()
    with pytest.raises(ScanError, match="single slice"):
        load_scan(tmp_path / "one")


def test_damaged_and_foreign_files_beside_a_series(tmp_path):
    """A cut last slice is found (GDCM drops it and the volume stays evenly spaced); a text file, a
    DICOMDIR and a non-image DICOM object beside the slices are not slices and do not stop the load."""
    files = write_dicom_series(_ct(size=(8, 6, 6)), tmp_path / "s")
    (tmp_path / "s" / "notes.txt").write_text("hello")
    meta = pydicom.dataset.FileMetaDataset()
    meta.MediaStorageSOPClassUID = pydicom.uid.MediaStorageDirectoryStorage
    meta.MediaStorageSOPInstanceUID = pydicom.uid.generate_uid()
    meta.TransferSyntaxUID = pydicom.uid.ExplicitVRLittleEndian
    dicomdir = pydicom.dataset.FileDataset("DICOMDIR", {}, file_meta=meta, preamble=b"\0" * 128)
    dicomdir.FileSetID = "STUDY"
    dicomdir.save_as(tmp_path / "s" / "DICOMDIR", enforce_file_format=True)
    sr = pydicom.dcmread(files[0])
    sr.SOPClassUID = pydicom.uid.UID("1.2.840.10008.5.1.4.1.1.88.11")          # Basic Text SR
    sr.file_meta.MediaStorageSOPClassUID = sr.SOPClassUID
    sr.SeriesInstanceUID = pydicom.uid.generate_uid()
    del sr.PixelData
    sr.save_as(tmp_path / "s" / "report.dcm")
    assert load_scan(tmp_path / "s", series_uid=pydicom.dcmread(files[0]).SeriesInstanceUID).image.GetSize() \
        == (8, 6, 6)
    data = files[-1].read_bytes()
    files[-1].write_bytes(data[: int(0.6 * len(data))])
    with pytest.raises(ScanError, match="1 DICOM file.* cannot be read .first: slice_0005.dcm"):
        load_scan(tmp_path / "s", series_uid=pydicom.dcmread(files[0]).SeriesInstanceUID)


def test_a_slice_that_lost_its_series_uid_is_not_left_out_silently(tmp_path):
    """The last slice of six without its SeriesInstanceUID (a stripped copy): GDCM lists it as a
    one-slice series of its own, and the chosen series loaded 5 of 6 slices, evenly spaced, without
    a word. Now that slice counts as a damaged file of the series."""
    files = write_dicom_series(_ct(size=(8, 6, 6)), tmp_path / "s")
    uid = pydicom.dcmread(files[0]).SeriesInstanceUID
    ds = pydicom.dcmread(files[-1])
    del ds.SeriesInstanceUID
    ds.save_as(files[-1])
    assert sorted(x.n_slices for x in list_dicom_series(tmp_path / "s")) == [1, 5]
    with pytest.raises(ScanError, match="1 DICOM file.* cannot be read .first: slice_0005.dcm"):
        load_scan(tmp_path / "s", series_uid=uid)


# ------------------------------------------------------------------------------ header geometry
def _nifti_with(path, pixdim=None, dims=None, sform=True, compress=False):
    """An int16 CT .nii (or .nii.gz) whose header fields are then overwritten: ``pixdim`` (voxel
    edges, mm), ``dims`` (the sizes, the pixel bytes stay those of 12 x 10 x 6), ``sform=False``
    clears the sform and qform codes (then the voxel size comes from pixdim alone)."""
    import struct

    plain = path.with_name("plain.nii")
    sitk.WriteImage(_ct(), str(plain))
    d = bytearray(plain.read_bytes())
    for i, v in enumerate(pixdim or []):
        struct.pack_into("<f", d, 80 + 4 * i, v)
    for i, v in enumerate(dims or []):
        struct.pack_into("<h", d, 42 + 2 * i, v)
    if not sform:
        struct.pack_into("<hh", d, 252, 0, 0)
    path.write_bytes(gzip.compress(bytes(d)) if compress else bytes(d))
    plain.unlink()
    return path


@pytest.mark.parametrize("sform", [True, False])
@pytest.mark.parametrize("bad", [0.0, float("nan")])
def test_a_nifti_voxel_size_of_zero_or_nan_is_refused_not_read_as_1_mm(tmp_path, bad, sform):
    # ITK read these as 1 mm voxels without a word: every volume and diameter would be wrong.
    for compress in (False, True):
        f = _nifti_with(tmp_path / ("a.nii.gz" if compress else "a.nii"), pixdim=[bad, 0.8, 1.0],
                        sform=sform, compress=compress)
        with pytest.raises(ScanError, match="voxel size .* positive number of mm"):
            load_scan(f)


def test_a_negative_nifti_voxel_edge_is_a_flipped_axis_and_loads(tmp_path):
    scan = load_scan(_nifti_with(tmp_path / "a.nii", pixdim=[-0.8, 0.8, 1.0], sform=False))
    assert scan.meta["spacing_mm"] == [0.8, 0.8, 1.0]


def test_voxel_sizes_and_fields_of_view_no_ct_has_are_refused(tmp_path):
    # 1000 mm voxels (a file in micrometres): the segmenter resampled that to a volume of km.
    with pytest.raises(ScanError, match=r"voxel size \(1000, 1000, 1000\) mm: over 20 mm"):
        load_scan(_nifti_with(tmp_path / "um.nii", pixdim=[1000.0, 1000.0, 1000.0]))
    img = _ct()
    img.SetSpacing((0.8, 0.8, 19.0))                       # 19 mm: thick, but a voxel edge a CT can have
    sitk.WriteImage(img, str(tmp_path / "thick.nrrd"))
    assert load_scan(tmp_path / "thick.nrrd").meta["spacing_mm"] == [0.8, 0.8, 19.0]
    big = sitk.Image([300, 2, 2], sitk.sitkInt16)
    big.SetSpacing((10.0, 1.0, 1.0))                       # 3 m along x
    sitk.WriteImage(big, str(tmp_path / "wide.nrrd"))
    with pytest.raises(ScanError, match=r"covers \(3000, 2, 2\) mm: over 2 m"):
        load_scan(tmp_path / "wide.nrrd")
    text = (tmp_path / "thick.nrrd").read_bytes().replace(b"(0.80000000000000004,0,0)", b"(0,0,0)")
    assert text != (tmp_path / "thick.nrrd").read_bytes()
    (tmp_path / "zero.nrrd").write_bytes(text)
    with pytest.raises(ScanError, match=r"zero.nrrd (has voxel size|.*damaged)"):
        load_scan(tmp_path / "zero.nrrd")


@pytest.mark.parametrize("compress", [False, True])
def test_a_header_with_huge_sizes_is_refused_before_any_voxel_is_allocated(tmp_path, compress, monkeypatch):
    f = _nifti_with(tmp_path / ("big.nii.gz" if compress else "big.nii"), dims=[30000, 30000, 30000],
                    pixdim=[0.01, 0.01, 0.01], compress=compress)
    monkeypatch.setattr(sitk.ImageFileReader, "Execute",
                        lambda self: pytest.fail("the pixels were read for a header the file cannot hold"))
    with pytest.raises(ScanError, match=r"30000 x 30000 x 30000 voxels .*header is damaged"):
        load_scan(f)


def _drop(f, *names):
    ds = pydicom.dcmread(f)
    for n in names:
        delattr(ds, n)
    ds.save_as(f)


@pytest.mark.parametrize("case, edit, match", [
    ("PixelSpacing 0", lambda f: _move(f, PixelSpacing=["0", "0"]), "8 of 8 slices give no valid pixel spacing"),
    ("no PixelSpacing", lambda f: _drop(f, "PixelSpacing"), "8 of 8 slices give no valid pixel spacing"),
    ("no position", lambda f: _drop(f, "ImagePositionPatient"), "8 of 8 slices have no position"),
])
def test_dicom_slices_without_a_voxel_size_or_position_are_refused(tmp_path, case, edit, match):
    # GDCM read a missing or 0 PixelSpacing as 1 mm without a word (the true 0.8 mm: every volume
    # 1.6 times too large), and guessed the order of slices without a position.
    files = write_dicom_series(_ct(size=(8, 6, 8)), tmp_path / "d")
    for f in files:
        edit(f)
    with pytest.raises(ScanError, match=match):
        load_scan(tmp_path / "d")


def test_a_series_of_another_modality_is_warned_about(tmp_path):
    # An MR series loaded without a word (its values can look like HU).
    files = write_dicom_series(_ct(size=(8, 6, 5)), tmp_path / "mr")
    for f in files:
        _move(f, Modality="MR")
    assert any("modality MR, not CT" in w for w in load_scan(tmp_path / "mr").meta["warnings"])
    write_dicom_series(_ct(size=(8, 6, 5)), tmp_path / "ct")
    assert load_scan(tmp_path / "ct").meta["warnings"] == []


@pytest.mark.parametrize("suffix", [".nrrd", ".mha"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_infinite_voxels_are_refused(tmp_path, suffix, bad):
    # They loaded; a NaN block in a real CT made the network's whole segmentation empty, and the
    # user was told the scan had no atrium.
    arr = sitk.GetArrayFromImage(_ct(dtype=np.float32)).astype(np.float32)
    arr[2, 3, 4:7] = bad
    img = sitk.GetImageFromArray(arr)
    sitk.WriteImage(img, str(tmp_path / f"a{suffix}"))
    with pytest.raises(ScanError, match=rf"a{suffix} has 3 voxels that are NaN or infinite"):
        load_scan(tmp_path / f"a{suffix}")
