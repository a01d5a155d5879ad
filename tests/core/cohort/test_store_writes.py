"""The store's writes: atomic files for every kind, invalidation, dropping paths, one Project
shared by threads. Each test states what a user would lose if it broke."""
from __future__ import annotations

import threading

import numpy as np
import pytest
import SimpleITK as sitk
from tests.core.cohort.cohort_testkit import cohort_meshes

from laa_core.cohort import store as store_mod
from laa_core.cohort.store import Project


def _image(value, pixel=np.int16):
    img = sitk.GetImageFromArray(np.full((4, 5, 6), value, dtype=pixel))
    img.SetSpacing((0.7, 0.7, 1.0))
    return img


def _temp_files(project):
    return [p for p in (project.root / "arrays").rglob("*") if p.name.startswith(".tmp-")]


def _pair(d, n=5):
    return {"distance": d, "path": np.full((3, n, 3), d, dtype=np.float32), "faces": [[0, 1, 2]]}


def _cohort(project, n=3):
    ids = [project.add_patient() for _ in range(n)]
    for pid, m in zip(ids, cohort_meshes(n)):
        project.set_mesh(pid, "laa", m)
    return ids


@pytest.mark.parametrize("what", ["scan", "mask", "path"])
def test_a_failed_rename_keeps_the_old_file_and_leaves_no_temporary(project, monkeypatch, what):
    """The temporary is complete but the final rename fails (disk error, kill): the old scan,
    mask or geodesic path is still what the project returns, and nothing half-done stays."""
    ids = _cohort(project, 2)
    pid = ids[0]
    write = {"scan": lambda v: project.set_scan(pid, _image(v)),
             "mask": lambda v: project.set_mask(pid, "user", _image(v % 3, np.uint8)),
             "path": lambda v: project.save_pair(ids[0], ids[1], "K", _pair(float(v)))}[what]

    def read():
        if what == "path":
            return float(project.load_path(ids[0], ids[1], "K")[0][0, 0, 0])
        img = project.get_scan(pid) if what == "scan" else project.get_mask(pid, "user")
        return int(sitk.GetArrayFromImage(img)[0, 0, 0])

    write(1)
    assert read() == 1
    seen = []
    real_replace = store_mod.os.replace

    def failing_replace(src, dst):
        seen.append(src)
        assert _temp_files(project), "the new content must be complete in a temporary file first"
        raise OSError("I/O error")

    monkeypatch.setattr(store_mod.os, "replace", failing_replace)
    with pytest.raises(OSError, match="I/O error"):
        write(2)
    monkeypatch.setattr(store_mod.os, "replace", real_replace)
    assert seen and read() == 1
    assert not _temp_files(project)
    assert project.check() == [] and project.remove_orphan_files(min_age_s=0) == 0
    write(2)                                     # and the next write works
    assert read() == 2 and project.check() == []


def test_invalidate_pairs_by_patient_key_and_all(project):
    ids = _cohort(project, 3)
    for key in ("K1", "K2"):
        for s in ids:
            for t in ids:
                if s != t:
                    project.save_pair(s, t, key, _pair(1.0))
    files = lambda: sorted(p.name for p in (project.root / "arrays" / "paths").iterdir())  # noqa: E731
    assert len(files()) == 12
    assert project.invalidate_pairs(pid=ids[0], key="K1") == 4       # its 4 pairs under K1 only
    assert sorted(project.missing_pairs("K1")) == sorted(
        [(ids[0], ids[1]), (ids[0], ids[2]), (ids[1], ids[0]), (ids[2], ids[0])])
    assert project.missing_pairs("K2") == [] and len(files()) == 8
    assert project.invalidate_pairs(key="K2") == 6
    assert len(project.missing_pairs("K2")) == 6 and len(project.pair_results("K1")) == 2
    assert project.invalidate_pairs(pid=ids[1]) == 2               # the K1 pairs left between 1 and 2
    assert project.pair_results() == [] and files() == []
    assert project.invalidate_pairs() == 0 and project.check() == []


def test_drop_paths_keeps_the_results(project):
    ids = _cohort(project, 3)
    project.save_pair(ids[0], ids[1], "K", _pair(2.0))
    project.save_pair(ids[1], ids[0], "K", _pair(4.0))
    project.save_pair(ids[0], ids[2], "K", {"distance": 5.0})        # no path stored
    assert project.drop_paths([(ids[0], ids[1]), (ids[0], ids[2]), (ids[2], ids[1])], "K") == 1
    assert project.load_path(ids[0], ids[1], "K") is None
    assert project.load_path(ids[1], ids[0], "K")[0].shape == (3, 5, 3)   # the other direction stays
    _, D, Dd = project.distance_matrix("K")
    assert Dd[0, 1] == 2.0 and D[0, 1] == 3.0 and Dd[0, 2] == 5.0
    assert project.missing_pairs("K").count((ids[0], ids[1])) == 0       # the result is still done
    assert len(list((project.root / "arrays" / "paths").iterdir())) == 1
    assert project.drop_paths([(ids[1], ids[0])], "other-key") == 0
    assert project.check() == []


def test_one_project_shared_by_threads(project):
    """The GUI shares one Project between its workers: concurrent writes, reads and a mesh
    replacement never raise, never lose a result, and leave a consistent project."""
    ids = _cohort(project, 5)
    pairs = [(a, b) for a in ids for b in ids if a != b]
    errors, barrier = [], threading.Barrier(4)

    def run(fn):
        try:
            barrier.wait(10)
            fn()
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    def writer(part):
        for _ in range(4):                      # re-saving replaces the result (and its path file)
            for s, t in part:
                assert project.save_pair(s, t, "K", _pair(1.0))

    def reader():
        for _ in range(80):
            got, D, _ = project.distance_matrix("K")
            assert got == ids and np.all(np.isnan(D) | (D == 1.0) | np.eye(len(ids), dtype=bool))
            project.patients()

    def other():
        for k in range(20):
            project.set_setting("gui.counter", k)
            project.set_scan(ids[4], _image(k))

    threads = [threading.Thread(target=run, args=(f,)) for f in
               (lambda: writer(pairs[::2]), lambda: writer(pairs[1::2]), reader, other)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    assert project.missing_pairs("K") == [] and len(project.pair_results("K")) == len(pairs)
    assert project.get_setting("gui.counter") == 19
    assert int(sitk.GetArrayFromImage(project.get_scan(ids[4]))[0, 0, 0]) == 19
    assert project.check() == [] and not _temp_files(project)
    assert project.remove_orphan_files(min_age_s=0) == 0


def test_a_new_patient_comes_with_its_scan_and_meshes_or_not_at_all(project, monkeypatch):
    """``add_patient(scan=, meshes=)`` is one transaction: a failure while writing the scan (the
    last file) leaves no patient, no row and no file; a refused ID likewise; when it succeeds the
    patient has every part at once. A user would otherwise find a patient without its scan."""
    laa, atrium = cohort_meshes(2)
    pid = project.add_patient(name="first", scan=_image(7), meshes={"laa": laa})
    assert pid == "LAA-0001" and project.get_patient(pid).state["scan"] and project.get_patient(pid).state["laa"]
    assert sitk.GetArrayFromImage(project.get_scan(pid)).max() == 7
    assert np.array_equal(project.get_mesh(pid, "laa").verts, laa.verts)
    files = sorted(p for p in (project.root / "arrays").rglob("*") if p.is_file())

    def disk_full(image, path, *args):
        open(path, "wb").write(b"\0" * 10)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sitk, "WriteImage", disk_full)
    with pytest.raises(OSError, match="No space"):
        project.add_patient(scan=_image(8), meshes={"laa": laa, "atrium": atrium})
    monkeypatch.undo()
    with pytest.raises(store_mod.ProjectError, match="already exists"):
        project.add_patient(patient_id=pid, scan=_image(9), meshes={"atrium": atrium})
    with pytest.raises(store_mod.ProjectError, match="mesh kind"):
        project.add_patient(meshes={"lungs": atrium})
    assert project.patient_ids() == [pid] and project.check() == []
    assert sorted(p for p in (project.root / "arrays").rglob("*") if p.is_file()) == files
    assert project.add_patient(meshes={"atrium": atrium}) == "LAA-0002"   # the next automatic ID
    assert project.get_patient("LAA-0002").state["atrium"] and not project.get_patient("LAA-0002").state["scan"]
