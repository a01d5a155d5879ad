"""De-identification end to end: a DICOM series full of identifying fields goes through the CLI
(import-ct, export, list, place, report); then every file of the project, every export, the PDF
text, the log files and the console output are searched for every identifying value."""
from __future__ import annotations

import gzip
import json
import re
import logging
import shutil
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest

from laa_core.cli import main

#: identifying values a hospital export carries (every one must stay out of what we write)
PHI = {
    "PatientName": "Marchetti^Ottavia^Gwendolyn", "PatientID": "MRN-55019873", "PatientBirthDate": "19470619",
    "PatientAddress": "17 Quayside Terrace Brackwater", "InstitutionName": "Hollowmere Infirmary",
    "InstitutionAddress": "3 Lantern Row Brackwater", "ReferringPhysicianName": "Vandersloot^Perpetua",
    "PerformingPhysicianName": "Okonkwo^Thaddeus", "OperatorsName": "Lindqvist^Ebba",
    "AccessionNumber": "ACC90817263", "StudyID": "STU77120", "StudyDate": "20230911",
    "StudyTime": "142233", "SeriesDate": "20230911", "AcquisitionDate": "20230911",
    "DeviceSerialNumber": "SN-QX-908172", "StationName": "CTROOM-NORTHWING",
    "OtherPatientIDs": "ALTID-448812", "PatientTelephoneNumbers": "555-0142-77",
    "InstitutionalDepartmentName": "Heartwell Unit", "StudyDescription": "Cardiac CTA Marchetti",
}
#: the folder the hospital named after the patient
FOLDER = "Marchetti_Ottavia_CTA_19470619"


def identifying_values(uids) -> list[str]:
    """Every value and every name token (> 3 characters) that must not appear, plus the UIDs."""
    out = set(uids) | {FOLDER}
    for value in PHI.values():
        out.add(value)
        out.update(t for t in value.replace("^", " ").replace("-", " ").split() if len(t) > 3
                   and not t.isdigit() or (t.isdigit() and len(t) >= 6))
    out -= {"Cardiac", "Unit", "Terrace", "Infirmary", "Row"}   # common words: the full values cover them
    return sorted(out)


def readable_text(path: Path) -> str:
    """The text a person or a program can read back from ``path``: whole text files; the headers,
    names and metadata of binary formats (not their numbers, where any 4 letters occur by chance)."""
    name = path.name.lower()
    data = path.read_bytes()
    parts = [path.name]
    if name.endswith((".nii.gz", ".nii")):
        raw = gzip.decompress(data) if name.endswith(".gz") else data
        vox_offset = int(np.frombuffer(raw[108:112], "<f4")[0])
        parts.append(raw[:max(vox_offset, 348)].decode("latin-1"))        # header + extensions
        import SimpleITK as sitk

        reader = sitk.ImageFileReader()
        reader.SetFileName(str(path))
        reader.ReadImageInformation()
        parts += [f"{k}={reader.GetMetaData(k)}" for k in reader.GetMetaDataKeys()]
    elif name.endswith(".npz"):
        with np.load(path, allow_pickle=False) as z:
            for key in z.files:
                arr = z[key]
                parts.append(key)
                assert arr.dtype.kind in "biuf", f"{path.name}:{key} holds {arr.dtype} values"
    elif name.endswith((".sqlite", ".db")):
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        parts += list(con.iterdump())
        con.close()
    elif name.endswith((".sqlite-wal", ".sqlite-shm", ".db-wal", ".db-shm")):
        assert name.endswith("shm") or len(data) == 0, f"{path.name}: not checkpointed"
    elif name.endswith(".pdf"):
        for tool in ("pdftotext", "pdfinfo"):
            cmd = [tool, str(path), "-"] if tool == "pdftotext" else [tool, str(path)]
            parts.append(subprocess.run(cmd, capture_output=True, check=True).stdout.decode("utf-8", "replace"))
    elif name.endswith((".vtp", ".vtk", ".ply", ".stl", ".obj", ".off")):
        import pyvista as pv

        mesh = pv.read(path)
        parts += list(mesh.array_names) + [str(mesh.field_data[k]) for k in mesh.field_data.keys()]
        if name.endswith(".ply"):
            parts.append(data[:data.find(b"end_header")].decode("latin-1"))
    elif name.endswith((".png", ".gif", ".jpg")):
        from PIL import Image

        with Image.open(path) as im:
            parts += [f"{k}={v}" for k, v in im.info.items() if isinstance(v, (str, bytes))]
    else:
        parts.append(data.decode("utf-8", "replace"))
    return "\n".join(parts)


def found_in(text: str, values) -> list[str]:
    """The values that occur in ``text`` as whole words (any case)."""
    return [v for v in values if re.search(r"(?<![A-Za-z0-9])" + re.escape(v) + r"(?![A-Za-z0-9])", text,
                                            re.IGNORECASE)]


def leaks(folder: Path, values) -> list[tuple[str, str]]:
    out = []
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            out += [(str(p.relative_to(folder)), v) for v in found_in(readable_text(p), values)]
    return out


@pytest.fixture(scope="module")
def dicom_ct(tmp_path_factory):
    """(DICOM folder, its UIDs) of a synthetic LA phantom CT with every identifying field filled."""
    import pydicom

    from laa_core.io.scan import write_dicom_series
    from laa_core.segmentation.phantoms import make_phantom

    image, _, _ = make_phantom(3, spacing=2.0, source="synthetic", family="windsock")
    folder = tmp_path_factory.mktemp("hospital") / FOLDER
    files = write_dicom_series(image, folder, series_description="CTA Marchetti 0.6mm", patient=PHI)
    ds = pydicom.dcmread(files[0])
    uids = [ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.FrameOfReferenceUID] + \
           [pydicom.dcmread(f, stop_before_pixels=True).SOPInstanceUID for f in files[:3]]
    return folder, uids


def test_dicom_import_export_report_and_logs_hold_no_identifying_value(dicom_ct, tmp_path, monkeypatch, capsys,
                                                                      caplog):
    from laa_core.analysis.placement import place
    from laa_core.cohort.standin import fake_match
    from laa_core.cohort.store import Project

    folder, uids = dicom_ct
    values = identifying_values(uids)
    home = tmp_path / "home"
    monkeypatch.setenv("LAA_STUDIO_HOME", str(home))
    caplog.set_level(logging.DEBUG)                    # every record reaches the log file
    proj = tmp_path / "proj"
    demo = Path(__file__).resolve().parents[2] / "resources" / "demo"
    if not (demo / "project.sqlite").is_file():
        pytest.skip("the shipped demo cohort (resources/demo) is not installed")
    shutil.copytree(demo, proj)                                     # a clustered cohort to report on
    outputs = []

    def cli(*args):
        rc = main([str(a) for a in args])
        out, err = capsys.readouterr()
        outputs.append(out + err)
        assert rc == 0, err
        return out

    res = json.loads(cli("-v", "import-ct", proj, folder, "--id", "P-001", "--json"))
    assert res["patient_id"] == "P-001" and res["measurements"]["volume_ml"] > 0
    exports = tmp_path / "exports"
    for what, suffix in (("laa", ".vtp"), ("atrium", ".ply"), ("mask", ".nii.gz"), ("plane", ".json"),
                         ("measurements", ".json")):
        cli("-v", "export", proj, "--id", "P-001", "--what", what, "--out", exports / f"P-001_{what}{suffix}")
    cli("-v", "project", "list", proj, "--json")
    placement = exports / "placement.json"        # placed with the stand-in matcher (fast), as `place --json`
    with Project.open(proj) as p:
        placement.write_text(json.dumps(place(p, p.get_mesh("P-001", "laa"), match_fn=fake_match)))
    cli("-v", "report", proj, "--patient", "P-001", "--placement", placement, "--out", exports / "P-001.pdf")
    assert (exports / "P-001.pdf").read_bytes()[:5] == b"%PDF-"
    assert "P-001" in readable_text(exports / "P-001.pdf")          # the search does read the PDF text
    # the scan was imported for real: it is in the project with its geometry
    with Project.open(proj) as p:
        assert p.get_scan("P-001").GetSize()[2] == len(list(folder.iterdir()))
        meta = p.get_patient("P-001").meta
        assert meta["scan"]["pseudonym"].startswith("anon-")
    con = sqlite3.connect(proj / "project.sqlite")
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    found = leaks(proj, values) + leaks(exports, values) + leaks(home, values)
    found += [("console", v) for o in outputs for v in found_in(o, values)]
    found += [("log records", v) for v in found_in(caplog.text, values)]
    assert len(caplog.records) >= 3, "the commands logged nothing: the log search would prove nothing"
    assert not found, f"identifying values written: {found[:12]}"
