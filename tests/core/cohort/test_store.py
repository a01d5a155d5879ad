"""The project store: round trips, schema migration, keys never mixed, invalidation, bad input."""
from __future__ import annotations

import sqlite3
import threading

import numpy as np
import pytest
import SimpleITK as sitk
from tests.core.cohort.cohort_testkit import cohort_meshes, cup

from laa_core.cohort import store as store_mod
from laa_core.cohort.standin import fake_match
from laa_core.cohort.store import SCHEMA_VERSION, Project, ProjectError
from laa_core.io.mesh import TriMesh


def _result(d, n=13):
    """A MatchResult-like dict with a path of 3 steps on ``n`` vertices."""
    return {"distance": d, "energy": d * d, "varifold": 0.1, "iterations": 7, "seconds": 0.5, "device": "cpu",
            "converged": True, "params": {"p": 1}, "path": np.random.default_rng(0).normal(size=(3, n, 3)),
            "faces": np.array([[0, 1, 2]])}


def test_patients_ids_names_and_state(project):
    a = project.add_patient()
    b = project.add_patient(name="Jane Doe", meta={"age": 71})
    c = project.add_patient("P-17")
    d = project.add_patient()
    assert (a, b, c, d) == ("LAA-0001", "LAA-0002", "P-17", "LAA-0003")
    pats = project.patients()
    assert [p.id for p in pats] == [a, b, c, d]
    assert pats[0].name is None and pats[1].name == "Jane Doe" and pats[1].meta == {"age": 71}
    assert set(pats[0].state) == set(store_mod.STATE_KEYS) and not any(pats[0].state.values())
    project.set_reviewed(b)
    project.set_mesh(b, "laa", cup())
    project.set_mesh(b, "atrium", cup(radius=20))
    project.set_plane(b, [1, 2, 3], [0, 0, 2], source="user")
    st = project.get_patient(b).state
    assert st["reviewed"] and st["laa"] and st["atrium"] and st["plane"] and not st["scan"]
    with pytest.raises(ProjectError, match="already exists"):
        project.add_patient("P-17")
    with pytest.raises(ProjectError, match="not allowed"):
        project.add_patient("../evil")
    project.remove_patient(b)
    assert project.patient_ids() == [a, c, d]
    assert not list((project.root / "arrays").rglob("*LAA-0002*"))  # its files are gone too
    with pytest.raises(ProjectError, match="no patient"):
        project.get_mesh(b, "laa")


def test_meshes_scans_masks_plane_measurements_settings_round_trip(tmp_path):
    root = tmp_path / "p"
    m = cup(bend=3.0)
    img = sitk.GetImageFromArray(np.arange(4 * 5 * 6, dtype=np.int16).reshape(4, 5, 6) - 100)
    img.SetSpacing((0.5, 0.6, 1.25))
    img.SetOrigin((-10.0, 5.0, 2.0))
    mask = sitk.GetImageFromArray((np.arange(120).reshape(4, 5, 6) % 3).astype(np.int32))
    mask.CopyInformation(img)
    with Project.create(root) as p:
        pid = p.add_patient()
        assert p.get_mesh(pid, "laa") is None and p.get_scan(pid) is None and p.get_plane(pid) is None
        p.set_mesh(pid, "laa", m)
        p.set_scan(pid, img)
        p.set_mask(pid, "model", mask)
        p.set_mask(pid, "user", sitk.Cast(mask > 0, sitk.sitkUInt8))
        p.set_plane(pid, [1.0, 2.0, 3.0], [0.0, 3.0, 4.0])
        p.set_measurements(pid, {"ostium_area_mm2": 312.5, "volume_ml": np.float64(4.2)})
        p.set_setting("session", {"patient": pid, "zoom": [1.5, 2]})
    with Project.open(root) as p:  # a fresh connection: everything came from disk
        got = p.get_mesh(pid, "laa")
        np.testing.assert_array_equal(got.verts, m.verts)
        np.testing.assert_array_equal(got.faces, m.faces)
        scan = p.get_scan(pid)
        np.testing.assert_array_equal(sitk.GetArrayFromImage(scan), sitk.GetArrayFromImage(img))
        assert scan.GetSpacing() == pytest.approx((0.5, 0.6, 1.25)) and scan.GetOrigin() == pytest.approx((-10, 5, 2))
        mm = p.get_mask(pid, "model")
        assert mm.GetPixelID() == sitk.sitkUInt8
        np.testing.assert_array_equal(sitk.GetArrayFromImage(mm), sitk.GetArrayFromImage(mask))
        assert sitk.GetArrayFromImage(p.get_mask(pid, "user")).max() == 1
        plane = p.get_plane(pid)
        np.testing.assert_allclose(plane["normal"], [0, 0.6, 0.8])
        assert plane["source"] == "auto"
        assert p.get_measurements(pid) == {"ostium_area_mm2": 312.5, "volume_ml": 4.2}
        assert p.get_setting("session") == {"patient": pid, "zoom": [1.5, 2]}
        assert p.get_setting("missing", 7) == 7
        st = p.get_patient(pid).state
        assert st["scan"] and st["mask_model"] and st["mask_user"] and st["plane"] and st["laa"]
        assert p.check() == []


def test_pairs_keys_never_mixed_and_symmetrised(project):
    ids = [project.add_patient() for _ in range(3)]
    for pid, m in zip(ids, cohort_meshes(3)):
        project.set_mesh(pid, "laa", m)
    assert len(project.missing_pairs("K1")) == 6
    d = {("LAA-0001", "LAA-0002"): 1.0, ("LAA-0002", "LAA-0001"): 3.0, ("LAA-0001", "LAA-0003"): 4.0,
         ("LAA-0003", "LAA-0001"): 4.0, ("LAA-0002", "LAA-0003"): 5.0, ("LAA-0003", "LAA-0002"): 7.0}
    for (s, t), v in d.items():
        project.save_pair(s, t, "K1", _result(v))
        project.save_pair(s, t, "K2", _result(100 + v))   # other parameters, same pairs
    assert project.missing_pairs("K1") == [] and len(project.missing_pairs("K3")) == 6
    got_ids, D, Dd = project.distance_matrix("K1")
    assert got_ids == ids
    np.testing.assert_allclose(Dd, [[0, 1, 4], [3, 0, 5], [4, 7, 0]])
    np.testing.assert_allclose(D, [[0, 2, 4], [2, 0, 6], [4, 6, 0]])   # mean of the two directions
    _, D2, _ = project.distance_matrix("K2")
    np.testing.assert_allclose(D2[0, 1], 102.0)
    _, D3, _ = project.distance_matrix("K3")
    assert np.isnan(D3[0, 1]) and D3[0, 0] == 0
    path, faces = project.load_path("LAA-0001", "LAA-0002", "K1")
    assert path.dtype == np.float32 and path.shape == (3, 13, 3) and faces.shape == (1, 3)
    row = [r for r in project.pair_results("K1") if (r["source"], r["target"]) == ("LAA-0002", "LAA-0001")][0]
    assert (row["energy"], row["varifold"], row["iterations"], row["device"], row["status"]) == (9.0, 0.1, 7, "cpu", "ok")
    assert row["params"] == {"p": 1}
    assert project.pair_keys() == {"K1": 6, "K2": 6}


def test_changing_a_laa_mesh_invalidates_its_pairs_only(project):
    ids = [project.add_patient() for _ in range(3)]
    meshes = cohort_meshes(3)
    for pid, m in zip(ids, meshes):
        project.set_mesh(pid, "laa", m)
    for s in ids:
        for t in ids:
            if s != t:
                project.save_pair(s, t, "K", _result(1.0))
    n_paths = len(list((project.root / "arrays" / "paths").iterdir()))
    assert n_paths == 6
    project.set_mesh(ids[0], "laa", meshes[0])          # the same mesh again: nothing changes
    assert project.missing_pairs("K") == []
    project.set_mesh(ids[0], "atrium", cup(radius=30))   # the atrium does not touch the distances
    assert project.missing_pairs("K") == []
    project.set_mesh(ids[0], "laa", cup(radius=3.0))     # a new LAA: its 4 pairs are gone
    assert sorted(project.missing_pairs("K")) == sorted([(ids[0], ids[1]), (ids[0], ids[2]),
                                                         (ids[1], ids[0]), (ids[2], ids[0])])
    assert len(list((project.root / "arrays" / "paths").iterdir())) == 2
    # a result computed on the old mesh (hash mismatch) is discarded, not stored
    old_shas = (store_mod.mesh_sha(meshes[0]), store_mod.mesh_sha(meshes[1]))
    assert project.save_pair(ids[0], ids[1], "K", _result(1.0), mesh_shas=old_shas) is False
    assert (ids[0], ids[1]) in project.missing_pairs("K")
    assert project.check() == []


def test_failed_and_nan_pairs_are_recorded_not_in_the_matrix(project):
    ids = [project.add_patient() for _ in range(2)]
    for pid, m in zip(ids, cohort_meshes(2)):
        project.set_mesh(pid, "laa", m)
    project.save_pair(ids[0], ids[1], "K", _result(float("nan")))
    project.save_failed_pair(ids[1], ids[0], "K", "source mesh is degenerate")
    rows = {(r["source"], r["target"]): r for r in project.pair_results("K")}
    assert rows[(ids[0], ids[1])]["status"] == "failed" and "not finite" in rows[(ids[0], ids[1])]["error"]
    assert rows[(ids[1], ids[0])]["error"] == "source mesh is degenerate"
    assert project.missing_pairs("K") == []                       # failed counts as done ...
    assert len(project.missing_pairs("K", retry_failed=True)) == 2  # ... unless retried
    _, D, Dd = project.distance_matrix("K")
    assert np.isnan(Dd[0, 1]) and np.isnan(D[0, 1])
    project.save_pair(ids[0], ids[1], "K", _result(2.0))          # a retry replaces the failure
    assert project.pair_results("K", status="ok")[0]["distance"] == 2.0


def test_clustering_runs(project):
    assert project.latest_clustering() is None
    r1 = project.save_clustering({"k": 3, "labels": np.array([0, 1, 2]), "mds": np.eye(3)[:, :2]})
    r2 = project.save_clustering({"k": 4, "labels": [0, 1, 2, 3], "key": "K"})
    assert r2 > r1
    last = project.latest_clustering()
    assert last["k"] == 4 and last["run_id"] == r2 and last["created"]
    assert project.get_clustering(r1)["mds"] == [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]
    assert [c["run_id"] for c in project.clusterings()] == [r1, r2]
    with pytest.raises(ProjectError):
        project.save_clustering({"bad": object()})


V1_DDL = store_mod.MIGRATIONS[0]


def test_migrates_a_hand_made_v1_database(tmp_path):
    root = tmp_path / "old"
    (root / "arrays" / "meshes").mkdir(parents=True)
    m = cup()
    np.savez(root / "arrays" / "meshes" / "A-laa-x.npz", verts=m.verts, faces=m.faces)
    con = sqlite3.connect(root / "project.sqlite")
    con.executescript(V1_DDL)
    con.execute("INSERT INTO patients (id, name, created, meta) VALUES ('A', NULL, '2025-01-01', '{}')")
    con.execute("INSERT INTO patients (id, name, created, meta) VALUES ('B', 'x', '2025-01-01', '{\"a\": 1}')")
    con.execute("INSERT INTO meshes VALUES ('A', 'laa', 'arrays/meshes/A-laa-x.npz', ?, ?, '2025-01-01')",
                (m.n_verts, m.n_faces))
    con.execute("INSERT INTO meshes VALUES ('B', 'laa', 'arrays/meshes/A-laa-x.npz', ?, ?, '2025-01-01')",
                (m.n_verts, m.n_faces))
    con.execute("INSERT INTO pairs (source, target, key, distance, status, created) "
                "VALUES ('A', 'B', 'K', 2.5, 'ok', '2025-01-01')")
    con.execute("INSERT INTO settings VALUES ('session', '{\"zoom\": 2}')")
    con.execute("PRAGMA user_version = 1")
    con.commit()
    con.close()
    with Project.open(root) as p:
        assert p.schema_version == SCHEMA_VERSION == 2
        assert p.patient_ids() == ["A", "B"] and p.get_patient("B").meta == {"a": 1}
        assert p.get_setting("session") == {"zoom": 2}
        np.testing.assert_array_equal(p.get_mesh("A", "laa").verts, m.verts)
        row = p.pair_results("K")[0]
        assert row["distance"] == 2.5 and row["varifold"] is None and row["device"] is None
        assert p.missing_pairs("K") == [("B", "A")]
        assert p.save_clustering({"k": 2}) == 1          # the v2 table exists
        assert p.check() == []
    with Project.open(root) as p:                        # opening again does not re-migrate
        assert p.schema_version == 2 and len(p.pair_results("K")) == 1


def test_bad_input_is_a_clear_error_and_leaves_the_store_intact(project, tmp_path):
    pid = project.add_patient()
    good = cup()
    project.set_mesh(pid, "laa", good)
    nan = cup()
    nan.verts[3, 1] = np.nan
    with pytest.raises(ProjectError, match="NaN"):
        project.set_mesh(pid, "laa", nan)
    with pytest.raises(ProjectError, match="faces"):
        project.set_mesh(pid, "laa", TriMesh(good.verts, good.faces[:2]))
    bad_idx = TriMesh(good.verts, good.faces.copy())
    bad_idx.faces[0, 0] = 10_000
    with pytest.raises(ProjectError, match="out of range"):
        project.set_mesh(pid, "laa", bad_idx)
    quads = TriMesh(good.verts, good.faces)
    quads.faces = np.zeros((5, 4), dtype=np.int64)   # a non-triangle face array
    with pytest.raises(ProjectError, match="triangle"):
        project.set_mesh(pid, "laa", quads)
    with pytest.raises(ProjectError, match="kind"):
        project.set_mesh(pid, "lung", good)
    with pytest.raises(ProjectError, match="SimpleITK"):
        project.set_scan(pid, np.zeros((3, 3, 3)))
    with pytest.raises(ProjectError, match="no patient"):
        project.set_plane("nobody", [0, 0, 0], [0, 0, 1])
    with pytest.raises(ProjectError, match="zero"):
        project.set_plane(pid, [0, 0, 0], [0, 0, 0])
    with pytest.raises(ProjectError, match="LAA mesh"):
        project.save_pair(pid, project.add_patient(), "K", _result(1.0))
    np.testing.assert_array_equal(project.get_mesh(pid, "laa").verts, good.verts)   # untouched
    assert project.check() == []
    # folders that are not projects, and a damaged database file
    with pytest.raises(ProjectError, match="not an LAA Studio project"):
        Project.open(tmp_path / "nothing")
    with pytest.raises(ProjectError, match="already holds a project"):
        Project.create(project.root)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "project.sqlite").write_bytes(b"this is not a database" * 100)
    with pytest.raises(ProjectError, match="cannot be read"):
        Project.open(junk)


def test_a_crash_while_writing_a_file_leaves_the_old_state(project, monkeypatch):
    pid = project.add_patient()
    good = cup()
    project.set_mesh(pid, "laa", good)

    written = []

    def boom(path, *a, **k):              # the disk fills up half-way through the temporary file
        with open(path, "wb") as fh:
            fh.write(b"PK\x03\x04 half a mesh")
        written.append(path)
        raise OSError("disk full")

    monkeypatch.setattr(store_mod.np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        project.set_mesh(pid, "laa", cup(radius=3))
    monkeypatch.undo()
    assert written and ".tmp-" in str(written[0])     # the failure happened in the temporary file
    np.testing.assert_array_equal(project.get_mesh(pid, "laa").verts, good.verts)
    assert not [p for p in (project.root / "arrays").rglob(".tmp-*")]  # no temp file left behind
    assert project.check() == [] and project.remove_orphan_files(min_age_s=0) == 0
    orphan = project.root / "arrays" / "meshes" / "LAA-0001-laa-deadbeef00.npz"   # as a crash before commit leaves
    orphan.write_bytes(b"x")
    assert project.remove_orphan_files() == 0 and orphan.exists()   # young: maybe another process's
    assert project.remove_orphan_files(min_age_s=0) == 1 and not orphan.exists()
    assert project.check() == []


def test_concurrent_writers_and_a_reader(tmp_path):
    """Two connections write pair results while a third reads matrices: no 'database is locked'."""
    root = tmp_path / "c"
    n = 6
    with Project.create(root) as p:
        ids = [p.add_patient() for _ in range(n)]
        for pid, m in zip(ids, cohort_meshes(n)):
            p.set_mesh(pid, "laa", m)
    pairs = [(a, b) for a in ids for b in ids if a != b]
    errors = []

    def writer(part):
        try:
            with Project.open(root) as w:
                for s, t in part:
                    w.save_pair(s, t, "K", {"distance": 1.0, "path": np.zeros((2, 5, 3)), "faces": [[0, 1, 2]]})
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    def reader():
        try:
            with Project.open(root) as r:
                for _ in range(20):
                    r.distance_matrix("K")
                    r.patients()
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(pairs[::2],)), threading.Thread(target=writer, args=(pairs[1::2],)),
               threading.Thread(target=reader)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    with Project.open(root) as p:
        assert p.missing_pairs("K") == [] and len(p.pair_results("K")) == n * (n - 1)
        assert p.check() == []
        assert sqlite3.connect(root / "project.sqlite").execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_stand_in_result_object_is_accepted(project):
    ids = [project.add_patient() for _ in range(2)]
    meshes = cohort_meshes(2)
    for pid, m in zip(ids, meshes):
        project.set_mesh(pid, "laa", m)
    res = fake_match(meshes[0], meshes[1])
    assert project.save_pair(ids[0], ids[1], "K", res)
    path, faces = project.load_path(ids[0], ids[1], "K")
    np.testing.assert_allclose(path, res.path, atol=1e-4)
    np.testing.assert_array_equal(faces, meshes[0].faces)
