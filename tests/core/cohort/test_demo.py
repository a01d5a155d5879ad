"""The demo cohort: build (with the stand-in matcher), clustering stored, private copies on first use."""
from __future__ import annotations

import importlib

import numpy as np
import pytest
from tests.core.cohort.cohort_testkit import cup

from laa_core.cohort import demo
from laa_core.elastic.presets import preset_key
from laa_core.cohort.standin import fake_match
from laa_core.cohort.store import Project, ProjectError


def _cup_cohort(n_per_family, seed=0, n_verts=None):
    """make_cohort's output shape, with tiny cups instead of synthetic LAAs (fast)."""
    from laa_core.synthetic import FAMILIES

    out = []
    for i, fam in enumerate(FAMILIES):
        for k in range(n_per_family):
            m = cup(radius=8 + 2 * i, depth=10 + 3 * k, bend=i)
            m.meta = {"family": fam, "seed": k, "ostium_origin": np.zeros(3), "ostium_normal": np.array([0, 0, 1.0])}
            out.append((f"{fam}_{k + 1:02d}", fam, m))
    return out


def test_build_and_copy_on_first_use(tmp_path, monkeypatch):
    import laa_core.synthetic

    monkeypatch.setattr(laa_core.synthetic, "make_cohort", _cup_cohort)
    out = tmp_path / "demo"
    s = demo.build(out, n_per_family=1, n_verts=None, preset="test", workers=1, match_fn=fake_match)
    assert (s["total"], s["pending"], s["failed"]) == (12, 0, 0)
    assert (out / "project.sqlite").is_file() and not (out / "project.sqlite-wal").exists()
    assert not (tmp_path / "demo.building").exists()
    key = preset_key("test")
    with Project.open(out) as p:
        pats = p.patients()
        assert [x.meta["family"] for x in pats] == ["chicken_wing", "windsock", "cactus", "cauliflower"]
        assert all(x.state["laa"] and x.state["plane"] and x.state["distances"] for x in pats)
        ids, D, _ = p.distance_matrix(key)
        assert np.all(np.isfinite(D))
        assert p.load_path(ids[0], ids[1], key) is not None and p.load_path(ids[1], ids[0], key) is None
        if hasattr(importlib.import_module("laa_core.analysis"), "analyse"):
            run = p.latest_clustering()
            assert run["run_id"] == s["clustering_run"]
            assert run["key"] == key and len(run["labels"]) == 4
        assert p.check() == []
    readme = (out / "README.md").read_text()
    assert "all 12 ordered pairs" in readme and "mean of the two directions" in readme
    shipped = sorted(f.relative_to(out) for f in out.rglob("*"))
    copy = demo.demo_project_path(data_dir=tmp_path / "user", source=out)
    assert copy != out and demo.demo_project_path(data_dir=tmp_path / "user", source=out) == copy
    with Project.open(copy) as p:                     # the copy is a working project ...
        p.set_setting("session", {"x": 1})
        p.remove_patient(p.patient_ids()[0])
    assert sorted(f.relative_to(out) for f in out.rglob("*")) == shipped   # ... the shipped one untouched
    with Project.open(out) as p:
        assert len(p.patient_ids()) == 4 and p.get_setting("session") is None
    fresh = demo.demo_project_path(data_dir=tmp_path / "user", source=out, refresh=True)
    with Project.open(fresh) as p:
        assert len(p.patient_ids()) == 4
    with pytest.raises(ProjectError, match="not installed"):
        demo.demo_project_path(data_dir=tmp_path / "user", source=tmp_path / "none")


def test_a_rebuild_keeps_the_files_shipped_beside_the_project(tmp_path, monkeypatch):
    """The covariates CSV lives in the demo folder but is not made by the build: a rebuild that
    replaces the folder must keep it (one rebuild once deleted it)."""
    import laa_core.synthetic

    monkeypatch.setattr(laa_core.synthetic, "make_cohort", _cup_cohort)
    out = tmp_path / "demo"
    demo.build(out, n_per_family=1, n_verts=None, preset="test", workers=1, match_fn=fake_match)
    (out / "covariates_synthetic.csv").write_text("patient_id,age\nLAA-0001,70\n")
    (out / "README.md").write_text("old readme")
    demo.build(out, n_per_family=1, n_verts=None, preset="test", workers=1, match_fn=fake_match)
    assert (out / "covariates_synthetic.csv").read_text() == "patient_id,age\nLAA-0001,70\n"
    assert (out / "README.md").read_text() != "old readme"      # the README is the new build's
    assert not (tmp_path / "demo.building").exists()
