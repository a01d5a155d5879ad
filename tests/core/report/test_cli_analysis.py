"""``laa-studio cluster``, ``place`` and ``report`` on a stored project (stand-in matcher)."""
from __future__ import annotations

import json

import pytest

from laa_core.cli import main
from laa_core.cohort import jobs
from laa_core.cohort.store import Project
from laa_core.io.mesh import save_mesh

from tests.core.report.report_fixtures import build_project, cheap_laa, fake_match


@pytest.fixture(scope="module")
def unclustered(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli") / "prj"
    build_project(root, n_per_family=2, cluster=False, real_shapes=False).close()
    return root


def test_cluster_stores_the_run_and_writes_json(unclustered, tmp_path, capsys):
    out = tmp_path / "c.json"
    assert main(["cluster", str(unclustered), "--preset", "test", "--runs", "10", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    r = json.loads(out.read_text())
    for key in ("k", "k_method", "labels", "kmeans", "agglomerative", "ari", "nmi", "inertia", "mds",
                "stress", "medoids", "dendrogram", "run_id", "key", "preset"):
        assert key in r
    assert f"K = {r['k']}" in text and "silhouette" in text
    # the header names what the column prints first: the median over runs, then the mean
    head = next(line for line in text.splitlines() if line.strip().startswith("score"))
    sil = next(line for line in text.splitlines() if line.strip().startswith("silhouette"))
    assert "K-means median (95% of runs); mean" in head
    assert sil.split()[1] == f"{r['kmeans']['silhouette']['median']:.3f}"
    assert "K by each rule: knee" in text and "stability (bootstrap Jaccard per cluster)" in text
    assert set(r["stability"]["patient"]) == set(r["labels"]) and r["k_method"] == "knee"
    with Project.open(unclustered) as prj:
        stored = prj.latest_clustering()
    assert stored["run_id"] == r["run_id"] and stored["labels"] == r["labels"]
    # families are recovered by the stand-in distances with K = 4 given
    assert main(["cluster", str(unclustered), "--preset", "test", "--k", "4", "--runs", "10",
                 "--method", "agglomerative"]) == 0
    with Project.open(unclustered) as prj:
        stored = prj.latest_clustering()
    assert stored["method"] == "agglomerative" and stored["k"] == 4
    # the paper's rule on request, without the stability
    assert main(["cluster", str(unclustered), "--preset", "test", "--k", "elbow", "--runs", "5",
                 "--bootstrap", "0"]) == 0
    with Project.open(unclustered) as prj:
        stored = prj.latest_clustering()
    assert stored["k_method"] == "elbow" and "stability" not in stored
    fam = {pid: pid[:3] for pid in stored["labels"]}
    assert all(len({stored["labels"][p] for p in fam if fam[p] == f}) == 1 for f in set(fam.values()))


def test_cluster_without_distances_names_the_step(tmp_path, capsys):
    root = tmp_path / "nodist"
    build_project(root, n_per_family=1, distances=False, real_shapes=False).close()
    assert main(["cluster", str(root), "--preset", "test"]) == 2
    assert "laa-studio distances" in capsys.readouterr().err
    assert main(["report", str(root), "--out", str(tmp_path / "x.pdf")]) == 2
    assert "laa-studio distances" in capsys.readouterr().err
    assert main(["cluster", str(root), "--preset", "test", "--k", "two"]) == 2


def test_place_a_new_mesh(unclustered, tmp_path, capsys, monkeypatch):
    assert main(["cluster", str(unclustered), "--preset", "test", "--k", "4", "--runs", "10"]) == 0
    capsys.readouterr()
    with Project.open(unclustered) as prj:
        before = prj.clusterings()
        labels = prj.latest_clustering()["labels"]
    new = cheap_laa(2, 0)
    new.verts[:] = new.verts * 1.01 + [5.0, -3.0, 2.0]      # a slightly bigger, moved cactus-like cup
    path = tmp_path / "new.ply"
    save_mesh(new, path)
    monkeypatch.setattr(jobs, "default_match_fn", lambda: fake_match)
    out_json = tmp_path / "placed.json"
    assert main(["place", str(unclustered), str(path), "--landmarks", "all", "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    placed = json.loads(out_json.read_text())
    assert placed["cluster"] == labels["CAC-01"] and f"nearest cluster: {placed['cluster']}" in text
    assert len(placed["landmarks"]) == 8 and set(placed["medoid_distances"]) == {"1", "2", "3", "4"}
    assert main(["place", str(unclustered), str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cluster"] == placed["cluster"]
    with Project.open(unclustered) as prj:
        assert prj.clusterings() == before                    # the cohort model is unchanged
        pid = prj.add_patient("NEW-1")
        prj.set_mesh(pid, "laa", new)
    # a patient outside the clustering gets a report from the placement file
    pdf = tmp_path / "new.pdf"
    assert main(["report", str(unclustered), "--patient", "NEW-1", "--out", str(pdf)]) == 2
    assert "laa-studio place" in capsys.readouterr().err
    assert main(["report", str(unclustered), "--patient", "NEW-1", "--placement", str(out_json),
                 "--out", str(pdf), "--date", "2026-02-03"]) == 0
    assert pdf.read_bytes().startswith(b"%PDF")


def test_references_command_stores_and_names_the_nearest_morphology(tmp_path, capsys, monkeypatch):
    prj = build_project(tmp_path / "refs", n_per_family=2, real_shapes=False)
    prj.close()
    monkeypatch.setattr(jobs, "default_match_fn", lambda: fake_match)
    assert main(["references", str(tmp_path / "refs"), "--per-family", "1"]) == 0
    out = capsys.readouterr().out
    assert "nearest conventional morphology" in out and "not a diagnosis" in out
    with Project.open(tmp_path / "refs") as p:
        r = p.latest_clustering()
        rec = p.get_setting(f"references:{r['key']}")
    assert len(rec["families"]) == 4 and set(next(iter(rec["distances"].values()))) == set(r["ids"])
    assert main(["references", str(tmp_path / "refs"), "--per-family", "0"]) == 2
