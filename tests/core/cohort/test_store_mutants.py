"""Store promises that mutation testing found untested (benchmarks/mutation_score.py, issue 17).

Each test names what a user would lose if the store broke that way: a plane that comes back
without its origin, the distances of a project read under the wrong parameter key, a failed
pair that forgets how it was run, a damaged file reported without its name.
"""
from __future__ import annotations

import numpy as np
import pytest
import SimpleITK as sitk
from tests.core.cohort.cohort_testkit import cohort_meshes

from laa_core.cohort.store import Project, ProjectError
from laa_core.elastic.presets import preset_key


def _laa_patients(project, n=2):
    ids = [project.add_patient() for _ in range(n)]
    for pid, m in zip(ids, cohort_meshes(n)):
        project.set_mesh(pid, "laa", m)
    return ids


def test_the_plane_comes_back_whole_and_a_half_valid_one_is_refused(project):
    """A plane is refused when either vector is wrong (not only when both are)."""
    pid = project.add_patient()
    project.set_plane(pid, [1, -2, 3.5], [0.0, 0.0, -2.0], source="user")
    got = project.get_plane(pid)
    assert got["origin"].tolist() == [1.0, -2.0, 3.5] and got["normal"].tolist() == [0.0, 0.0, -1.0]
    assert got["source"] == "user"
    good_o, good_n = [1.0, 2.0, 3.0], [0.0, 1.0, 0.0]
    for origin, normal in (([1.0, 2.0], good_n), (good_o, [0.0, 1.0, 0.0, 0.0]),
                           (good_o, [0.0, np.nan, 1.0]), ([np.inf, 0.0, 0.0], good_n)):
        with pytest.raises(ProjectError, match="finite origin"):
            project.set_plane(pid, origin, normal)
    with pytest.raises(ProjectError, match="normal is zero"):
        project.set_plane(pid, good_o, [0.0, 0.0, 0.0])
    with pytest.raises(ProjectError, match="'guess' unknown"):
        project.set_plane(pid, good_o, good_n, source="guess")
    assert project.get_plane(pid)["origin"].tolist() == [1.0, -2.0, 3.5]  # the refused ones changed nothing


def test_the_current_key_follows_the_recorded_run_then_the_preset(project):
    """The key whose distances the GUI, CLI and reports read. A wrong one shows another
    parameter set's distances, or none."""
    laa, test = preset_key("laa"), preset_key("test")
    assert project.current_key() == laa                              # no setting: the 'laa' preset
    a, b = _laa_patients(project)
    project.save_pair(a, b, "old-engine-key", {"distance": 1.0})
    project.save_pair(a, b, test, {"distance": 2.0})
    project.save_pair(b, a, test, {"distance": 2.0})
    project.set_setting("distance_key", {"preset": "laa", "key": "old-engine-key"})
    assert project.current_key() == "old-engine-key"                 # the key the last run recorded
    project.set_setting("preset", "test")                            # that record is for another preset
    assert project.current_key() == test
    project.set_setting("distance_key", {"preset": "test", "key": ""})
    assert project.current_key() == test                             # an empty record is no record
    project.set_setting("preset", "no-such-preset")
    assert project.current_key() == test                             # unknown preset: the key with results


def test_a_failed_pair_keeps_how_it_was_run_and_a_stale_one_is_dropped(project):
    a, b = _laa_patients(project)
    shas = project.mesh_shas()
    run = {"distance": float("nan"), "params": {"sigma": 2.5}, "seconds": 3.25, "device": "cpu"}
    assert project.save_pair(a, b, "K", run, mesh_shas=(shas[a], shas[b])) is True
    row = project.pair_results("K")[0]
    assert row["status"] == "failed" and row["params"] == {"sigma": 2.5}
    assert row["seconds"] == 3.25 and row["device"] == "cpu"
    # computed on a mesh that was replaced meanwhile: not stored, failed or not
    assert project.save_pair(b, a, "K", run, mesh_shas=(shas[b], "0" * 16)) is False
    assert project.save_pair(b, a, "K", {"distance": 1.0}, mesh_shas=("0" * 16, shas[a])) is False
    assert [(r["source"], r["target"]) for r in project.pair_results("K")] == [(a, b)]


def test_a_mask_that_is_not_an_image_is_a_clear_error(project):
    pid = project.add_patient()
    with pytest.raises(ProjectError, match="expected a SimpleITK.Image, got ndarray"):
        project.set_mask(pid, "model", np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(ProjectError, match="mask kind 'cnn' unknown"):
        project.set_mask(pid, "cnn", sitk.Image(4, 4, 4, sitk.sitkUInt8))
    assert project.get_mask(pid, "model") is None


def test_a_damaged_scan_file_is_named_with_the_readers_reason(project):
    pid = project.add_patient()
    project.set_scan(pid, sitk.Image(6, 5, 4, sitk.sitkInt16))
    [rel] = [r[0] for r in project._q("SELECT file FROM images WHERE patient_id = ?", (pid,))]
    (project.root / rel).write_bytes(b"not a nifti file")
    with pytest.raises(ProjectError) as err:
        project.get_scan(pid)
    text = str(err.value)
    assert f"the scan file of {pid} ({(project.root / rel).name}) is missing or damaged" in text
    assert "import it again (" in text and "\n" not in text and not text.endswith("()")


def test_a_computed_pair_keeps_its_run_record_and_a_path_without_faces(project):
    a, b = _laa_patients(project)
    path = np.arange(2 * 4 * 3, dtype=float).reshape(2, 4, 3)
    project.save_pair(a, b, "K", {"distance": 1.5, "energy": 2.0, "iterations": 9, "seconds": 0.75,
                                  "device": "cpu", "converged": True, "params": {"p": 2}, "path": path})
    row = project.pair_results("K")[0]
    assert (row["seconds"], row["converged"], row["iterations"], row["energy"]) == (0.75, 1, 9, 2.0)
    got, faces = project.load_path(a, b, "K")
    np.testing.assert_array_equal(got, path.astype(np.float32))
    assert faces.shape == (0, 3)                          # no faces given: an empty (0, 3) array


def test_a_pair_for_a_patient_without_an_laa_names_that_patient(project):
    a, b = _laa_patients(project)
    c = project.add_patient()
    for src, tgt in ((c, a), (b, c)):
        with pytest.raises(ProjectError, match=f"patient '{c}' has no LAA mesh"):
            project.save_pair(src, tgt, "K", {"distance": 1.0})
    with pytest.raises(ProjectError, match=f"got '{a}' twice"):
        project.save_pair(a, a, "K", {"distance": 1.0})
    assert project.pair_results("K") == []


def test_a_replaced_mesh_leaves_no_old_file_and_comes_back_labelled(project):
    from laa_core.io.mesh import TriMesh

    a, _ = _laa_patients(project)
    m1, m2 = cohort_meshes(3)[1:]
    project.set_mesh(a, "laa", m2)
    project.set_mesh(a, "atrium", m1)
    project.set_mesh(a, "atrium", m2)
    assert project.orphan_files() == [] and len(list((project.root / "arrays" / "meshes").iterdir())) == 3
    got = project.get_mesh(a, "atrium")
    assert got.meta["patient_id"] == a and got.meta["kind"] == "atrium"
    [rel] = [r[0] for r in project._q("SELECT file FROM meshes WHERE patient_id = ? AND kind = 'laa'", (a,))]
    (project.root / rel).write_bytes(b"damaged")
    with pytest.raises(ProjectError, match=f"the laa mesh file of {a} .* is missing or damaged"):
        project.get_mesh(a)
    with pytest.raises(ProjectError, match="only 2 faces"):
        project.set_mesh(a, "laa", TriMesh(np.eye(3), np.array([[0, 1, 2], [0, 2, 1]])))
    v = np.random.default_rng(0).normal(size=(10, 3))
    with pytest.raises(ProjectError, match=r"out of range \(0\.\.9\)"):
        project.set_mesh(a, "laa", TriMesh(v, np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4], [3, 4, 10]])))
