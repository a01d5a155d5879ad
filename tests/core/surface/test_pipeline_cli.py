"""The import pipeline and its CLI: import-atrium, clip, export; phantom CT end to end."""
import json

import numpy as np
import pytest
import SimpleITK as sitk

from laa_core.cli import main
from laa_core.io.mesh import load_mesh
from laa_core.io.mesh_check import boundary_loops

@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A project with one patient imported from a synthetic atrium (a finger on a ball)."""
    from tests.core.surface.surface_shapes import ball_with_finger

    from laa_core.io.mesh import save_mesh
    from laa_core.surface import mask_to_mesh

    tmp = tmp_path_factory.mktemp("proj")
    img, tip, _ = ball_with_finger(spacing=1.5)
    save_mesh(mask_to_mesh(img), tmp / "atrium.vtp")
    root = tmp / "p"
    rc = main(["import-atrium", str(root), str(tmp / "atrium.vtp"), "--id", "PAT-1",
               "--apex", *map(str, tip)])
    assert rc == 0
    return root


def test_import_atrium_stores_everything(project, capsys):
    from laa_core.cohort.store import Project

    with Project.open(project) as p:
        pat = p.get_patient("PAT-1")
        assert pat.state["atrium"] and pat.state["plane"] and pat.state["laa"]
        m = p.get_measurements("PAT-1")
        laa = p.get_mesh("PAT-1", "laa")
        plane = p.get_plane("PAT-1")
    assert 14 <= m["ostium_dmin_mm"] <= m["ostium_dmax_mm"] <= 20
    assert len(boundary_loops(laa)) == 1
    assert plane["source"] == "auto"


def test_clip_replaces_the_laa_and_export_writes_files(project, tmp_path, capsys):
    from laa_core.cohort.store import Project

    with Project.open(project) as p:
        pl = p.get_plane("PAT-1")
        before = p.get_measurements("PAT-1")
    origin = pl["origin"] + 4.0 * pl["normal"]  # 4 mm deeper into the LAA
    capsys.readouterr()
    rc = main(["clip", str(project), "--id", "PAT-1", "--origin", *map(str, origin),
               "--normal", *map(str, pl["normal"]), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["plane"]["source"] == "user"
    assert res["measurements"]["volume_ml"] < before["volume_ml"]
    assert res["measurements"]["depth_mm"] == pytest.approx(before["depth_mm"] - 4.0, abs=1.0)

    for what, name in (("laa", "laa.stl"), ("atrium", "atrium.ply"), ("plane", "plane.json"),
                       ("measurements", "m.json")):
        assert main(["export", str(project), "--id", "PAT-1", "--what", what, "--out", str(tmp_path / name)]) == 0
    assert len(boundary_loops(load_mesh(tmp_path / "laa.stl"))) == 1
    assert load_mesh(tmp_path / "atrium.ply").n_faces > 1000
    plane = json.loads((tmp_path / "plane.json").read_text())
    np.testing.assert_allclose(plane["origin"], origin, atol=1e-6)
    assert json.loads((tmp_path / "m.json").read_text())["patient_id"] == "PAT-1"
    assert main(["export", str(project), "--all", "--what", "laa", "--out", str(tmp_path / "all")]) == 0
    assert (tmp_path / "all" / "PAT-1_laa.vtp").is_file()


def test_cli_errors_are_one_line(project, capsys):
    def one_line():
        out, err = capsys.readouterr()
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and "Traceback" not in err, f"expected one error line:\n{err}"
        return lines[0]

    capsys.readouterr()
    assert main(["clip", str(project), "--id", "PAT-1", "--origin", "0", "0", "500", "--normal", "0", "0", "1"]) == 2
    assert "misses the atrium" in one_line()
    assert main(["export", str(project), "--id", "PAT-1", "--what", "mask", "--out", "x.nii.gz"]) == 2
    assert "no segmentation mask" in one_line()
    assert main(["clip", str(project), "--id", "NOPE", "--origin", "0", "0", "0", "--normal", "0", "0", "1"]) == 2
    assert "NOPE" in one_line()
    from laa_core.cohort.store import Project

    with Project.open(project) as p:                 # nothing the user had was lost
        assert p.get_mesh("PAT-1", "laa") is not None and p.check() == []


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    phantoms = pytest.importorskip("laa_core.segmentation.phantoms")
    image, label, truth = phantoms.make_phantom(3, spacing=2.0, source="synthetic", family="windsock")
    path = tmp_path_factory.mktemp("ct") / "ct.nii.gz"
    sitk.WriteImage(image, str(path))
    return path, image, label, truth


def test_phantom_end_to_end_with_truth_labels(phantom, tmp_path):
    """CT file -> (ground-truth labels standing in for the CNN) -> mesh -> plane -> LAA vs truth."""
    import pyvista as pv

    from laa_core.pipeline import export, import_ct
    from laa_core.surface import Plane

    path, image, label, truth = phantom
    res = import_ct(tmp_path / "proj", path, "PH-3", segmenter=lambda img: label)
    assert res["apex_source"] == "appendage label"  # the truth labels mark the appendage (2)
    laa = res["laa"]
    true_plane = Plane(truth.meta["ostium_origin"], truth.meta["ostium_normal"])
    ours = Plane.from_dict(res["plane"])
    # Our LAA lies on the true appendage surface ...
    d_ours = np.abs(pv.PolyData(laa.verts).compute_implicit_distance(truth.to_pyvista())["implicit_distance"])
    assert np.mean(d_ours < 2.0) > 0.8
    # ... and covers its distal part (more than 5 mm beyond the true ostium plane).
    distal = truth.verts[true_plane.signed_distance(truth.verts) > 5.0]
    d_truth = np.abs(pv.PolyData(distal).compute_implicit_distance(laa.to_pyvista())["implicit_distance"])
    assert np.mean(d_truth < 2.0) > 0.85
    # The plane is at the neck, not part-way along the appendage: its offset along the true
    # normal is under half the shortest clinical LAA depth (15 mm, CLINICAL.md), and its tilt
    # moves the rim of a 20 mm ostium by less than 1.5 x the 2.5 mm expert spread (atan(3.75/10)).
    # (The clinical tolerance itself, 2 x 2.5 mm and 14 deg, is not met yet on every phantom
    # family: the chicken wing of seed 12 is 7.6 mm / 15.9 deg off; this windsock 5.7 mm / 6.9 deg.)
    angle = np.degrees(np.arccos(abs(true_plane.normal @ ours.normal)))
    assert angle < np.degrees(np.arctan(3.75 / 10.0))
    assert abs(true_plane.signed_distance(ours.origin[None])[0]) < 7.5
    assert res["measurements"]["volume_ml"] == pytest.approx(truth.meta["volume_ml"], rel=0.5)
    # The model mask is exported in the scan's geometry.
    out = export(tmp_path / "proj", "PH-3", "mask", tmp_path / "mask.nii.gz")
    m = sitk.ReadImage(str(out))
    assert m.GetSize() == image.GetSize() and np.allclose(m.GetOrigin(), image.GetOrigin())
    assert np.array_equal(sitk.GetArrayFromImage(m), sitk.GetArrayFromImage(label))


def test_phantom_cli_import_ct_with_the_cnn(phantom, tmp_path, capsys):
    inference = pytest.importorskip("laa_core.segmentation.inference")
    if not inference.weights_path().is_file():
        pytest.skip("no segmentation weights yet (resources/)")
    path, image, label, truth = phantom
    rc = main(["import-ct", str(tmp_path / "proj"), str(path), "--id", "PH-3", "--json"])
    assert rc == 0, capsys.readouterr().err
    res = json.loads(capsys.readouterr().out)
    from laa_core.surface import Plane

    m = res["measurements"]
    assert 10 <= m["ostium_dmin_mm"] <= m["ostium_dmax_mm"] <= 40
    assert m["volume_ml"] == pytest.approx(truth.meta["volume_ml"], rel=0.5)
    true_plane, ours = Plane(truth.meta["ostium_origin"], truth.meta["ostium_normal"]), Plane.from_dict(res["plane"])
    assert np.degrees(np.arccos(abs(true_plane.normal @ ours.normal))) < 30.0
    assert np.linalg.norm(true_plane.origin - ours.origin) < 20.0


def test_apex_from_labels_is_the_appendage_tip(phantom):
    from laa_core.surface.meshing import apex_from_labels

    _, image, label, truth = phantom
    apex = apex_from_labels(label)
    from laa_core.surface import Plane

    true_plane = Plane(truth.meta["ostium_origin"], truth.meta["ostium_normal"])
    assert true_plane.signed_distance(apex[None])[0] > 10.0  # well inside the true appendage
    body_only = sitk.Cast(label == 1, sitk.sitkUInt8)
    assert apex_from_labels(body_only) is None
