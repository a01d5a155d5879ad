"""Clinical covariates: the feature tables' migration, values, user fields, CSV import/export, CLI."""
from __future__ import annotations

import logging
import sqlite3

import pytest

from laa_core.cli import main
from laa_core.cohort import covariates as cov
from laa_core.cohort import store as store_mod
from laa_core.cohort.store import Project, ProjectError


@pytest.fixture
def proj(tmp_path):
    p = Project.create(tmp_path / "proj")
    for pid in ("P1", "P2", "P3", "P4"):
        p.add_patient(pid)
    yield p
    p.close()


def _write(path, text, encoding="utf-8"):
    path.write_bytes(text.encode(encoding))
    return path


GOOD = ("patient_id,age,sex,af_type,cha2ds2_vasc,prior_stroke_tia,laa_thrombus,anticoagulation\n"
        "P1,71,female,paroxysmal,4,yes,no,yes\n"
        "P2,64.5,M,Persistent,2,no,,y\n"
        "P3,80,male,permanent,6,1,0,true\n")


# ---------------------------------------------------------------- schema
def test_new_and_old_projects_get_the_covariate_tables_once(tmp_path):
    root = tmp_path / "old"
    root.mkdir()
    con = sqlite3.connect(root / "project.sqlite")        # a v2 project written before covariates existed
    con.executescript(store_mod.MIGRATIONS[0] + store_mod.MIGRATIONS[1])
    con.execute("INSERT INTO patients (id, name, created, meta) VALUES ('A', NULL, '2025-01-01', '{}')")
    con.execute("PRAGMA user_version = 2")
    con.commit()
    con.close()
    with Project.open(root) as p:
        assert p._q("SELECT version FROM feature_schemas WHERE name = 'covariates'")[0][0] == 1
        cov.set_values(p, "A", {"age": 70})
    with Project.open(root) as p:                           # reopening migrates nothing twice
        assert cov.get_values(p, "A") == {"age": 70.0}
        assert p.check() == []
    con = sqlite3.connect(root / "project.sqlite")
    con.execute("UPDATE feature_schemas SET version = 99 WHERE name = 'covariates'")
    con.commit()
    con.close()
    with pytest.raises(ProjectError, match="newer LAA Studio"):
        Project.open(root)


def test_a_read_only_project_without_the_tables_reads_as_empty(tmp_path, monkeypatch):
    root = tmp_path / "old"
    root.mkdir()
    con = sqlite3.connect(root / "project.sqlite")        # v2, never opened by this version
    con.executescript(store_mod.MIGRATIONS[0] + store_mod.MIGRATIONS[1])
    con.execute("INSERT INTO patients (id, name, created, meta) VALUES ('A', NULL, '2025-01-01', '{}')")
    con.execute("PRAGMA user_version = 2")
    con.commit()
    con.close()
    monkeypatch.setattr(store_mod, "_writable", lambda r: False)
    with Project.open(root) as p:
        assert p.read_only
        assert [f.name for f in cov.fields(p)] == list(cov.BUILTIN_NAMES)
        assert cov.table(p) == {"A": {}} and set(cov.counts(p).values()) == {0}
        with pytest.raises(ProjectError, match="read-only"):
            cov.set_values(p, "A", {"age": 50})


# ---------------------------------------------------------------- values and fields
def test_values_are_checked_stored_and_cleared(proj):
    cov.set_values(proj, "P1", {"age": "71", "sex": "F", "af_type": "PERSISTENT", "cha2ds2_vasc": 3,
                                "prior_stroke_tia": "yes", "anticoagulation": False})
    assert cov.get_values(proj, "P1") == {"age": 71.0, "sex": "female", "af_type": "persistent",
                                          "cha2ds2_vasc": 3.0, "prior_stroke_tia": True,
                                          "anticoagulation": False}
    for bad, match in [({"age": 130}, "out of range"), ({"cha2ds2_vasc": 10}, "out of range"),
                       ({"cha2ds2_vasc": 2.5}, "whole number"), ({"sex": "femal"}, "one of female, male"),
                       ({"af_type": "persistant"}, "paroxysmal, persistent, permanent"),
                       ({"prior_stroke_tia": "maybe"}, "yes or no"), ({"age": "old"}, "number"),
                       ({"bmi": 25}, "no covariate field")]:
        with pytest.raises(cov.CovariateError, match=match):
            cov.set_values(proj, "P1", {"age": 50, **bad})
        assert cov.get_values(proj, "P1")["age"] == 71.0     # nothing of the bad call was written
    cov.set_values(proj, "P1", {"age": None, "sex": ""})
    assert "age" not in cov.get_values(proj, "P1") and "sex" not in cov.get_values(proj, "P1")
    with pytest.raises(ProjectError, match="no patient"):
        cov.set_values(proj, "nobody", {"age": 50})
    proj.remove_patient("P1")                                # values go with the patient
    assert proj._q("SELECT COUNT(*) FROM covariates")[0][0] == 0


def test_user_defined_fields(proj):
    lvef = cov.define_field(proj, cov.parse_field_spec("lvef:number:10-80"))
    nyha = cov.define_field(proj, cov.parse_field_spec("nyha:number:1-4:int"))
    cov.define_field(proj, cov.parse_field_spec("smoker:yesno"))
    cov.define_field(proj, cov.parse_field_spec("rhythm:category:sinus|AF|flutter"))
    cov.define_field(proj, cov.parse_field_spec("lvef:number:10-80"))          # same again: no-op
    assert [f.name for f in cov.fields(proj)][-4:] == ["lvef", "nyha", "smoker", "rhythm"]
    assert (lvef.lo, lvef.hi, nyha.integer) == (10.0, 80.0, True)
    cov.set_values(proj, "P2", {"lvef": "55", "nyha": 2, "smoker": "n", "rhythm": "af"})
    assert cov.get_values(proj, "P2") == {"lvef": 55.0, "nyha": 2.0, "smoker": False, "rhythm": "AF"}
    with pytest.raises(cov.CovariateError, match="from 10 to 80"):
        cov.set_values(proj, "P2", {"lvef": 5})
    for spec, match in [("lvef:number:0-100", "already exists"), ("age:number", "already exists"),
                        ("Bad Name:yesno", "not allowed"), ("x:colour", "not one of"),
                        ("x:category:only", "at least two"), ("x:number:9-1", "empty"),
                        ("x:yesno:1-2", "takes no detail"), ("x", "NAME:KIND"), ("x:number:a-b", "0-100")]:
        with pytest.raises(cov.CovariateError, match=match):
            cov.define_field(proj, cov.parse_field_spec(spec))
    with pytest.raises(cov.CovariateError, match="built-in"):
        cov.remove_field(proj, "age")
    assert cov.remove_field(proj, "lvef") == 1
    assert "lvef" not in cov.get_values(proj, "P2") and "lvef" not in [f.name for f in cov.fields(proj)]


# ---------------------------------------------------------------- CSV
def test_csv_import_export_round_trip(proj, tmp_path):
    s = cov.import_csv(proj, _write(tmp_path / "in.csv", GOOD))
    assert (s.rows, s.values_set, s.values_cleared) == (3, 20, 1)
    assert cov.get_values(proj, "P2") == {"age": 64.5, "sex": "male", "af_type": "persistent",
                                          "cha2ds2_vasc": 2.0, "prior_stroke_tia": False,
                                          "anticoagulation": True}
    assert cov.counts(proj)["age"] == 3 and cov.counts(proj)["laa_thrombus"] == 2
    out = tmp_path / "out.csv"
    assert cov.export_csv(proj, out) == 4                    # every patient, P4 with empty cells
    lines = out.read_text().splitlines()
    assert lines[0] == "patient_id," + ",".join(cov.BUILTIN_NAMES)
    assert lines[1] == "P1,71,female,paroxysmal,4,yes,no,yes"
    assert lines[4] == "P4" + "," * len(cov.BUILTIN_NAMES)
    before = cov.table(proj)
    cov.import_csv(proj, out)                                # re-importing the export changes nothing
    assert cov.table(proj) == before
    with pytest.raises(ValueError, match="exists; pass --force"):
        cov.export_csv(proj, out)
    assert cov.export_csv(proj, out, force=True) == 4
    db = proj.root / "project.sqlite"
    size = db.stat().st_size
    with pytest.raises(ValueError, match="project's own files"):
        cov.export_csv(proj, db, force=True)                 # never over the project's database
    assert db.stat().st_size == size and proj.check() == []


def test_partial_files_semicolons_decimal_commas_and_a_bom(proj, tmp_path):
    cov.import_csv(proj, _write(tmp_path / "a.csv", GOOD))
    text = "\ufeffpatient_id;age;lvef\r\nP1;71,5;60\r\n\r\nP4;;35,5\r\n"
    s = cov.import_csv(proj, _write(tmp_path / "b.csv", text), define=[cov.parse_field_spec("lvef:number:0-100")])
    assert s.defined == ["lvef"] and s.rows == 2
    assert cov.get_values(proj, "P1")["age"] == 71.5 and cov.get_values(proj, "P1")["sex"] == "female"
    assert cov.get_values(proj, "P4") == {"lvef": 35.5}
    assert cov.get_values(proj, "P3")["age"] == 80.0        # no row: untouched


def test_a_row_cut_short_keeps_the_values_of_its_missing_cells(proj, tmp_path):
    # The missing cells of a short row were read as empty cells: 'LAA-0001,60' (a line cut short,
    # or a column added in a text editor) cleared the patient's stored sex without a word.
    cov.set_values(proj, "P1", {"age": 50, "sex": "male", "af_type": "paroxysmal"})
    s = cov.import_csv(proj, _write(tmp_path / "short.csv", "patient_id,age,sex,af_type\nP1,60\nP2,70,,\n"))
    assert s.rows == 2
    assert cov.get_values(proj, "P1") == {"age": 60.0, "sex": "male", "af_type": "paroxysmal"}
    cov.import_csv(proj, _write(tmp_path / "clear.csv", "patient_id,age,sex,af_type\nP1,60,,\n"))
    assert cov.get_values(proj, "P1") == {"age": 60.0}          # empty cells clear


@pytest.mark.parametrize("text, match", [
    ("patient_id,age\nP1,70\nP9,60\n", r"row 3: unknown patient ID 'P9'"),
    ("patient_id,age\nP1,70\nP2,150\n", r"row 3 \(patient P2\): age is out of range: must be a number from 0 to 120"),
    ("patient_id,af_type\nP1,persistant\n", r"row 2 \(patient P1\): af_type is not one of paroxysmal, persistent"),
    ("patient_id,cha2ds2_vasc\nP1,3\nP2,2.5\nP3,11\n", r"row 3 .*whole number from 0 to 9.*1 more problem, in row 4"),
    ("patient_id,prior_stroke_tia\nP1,perhaps\n", r"row 2 .*prior_stroke_tia must be yes or no"),
    ("patient_id,age\nP1,70\nP1,71\n", r"row 3: patient 'P1' already appears in row 2"),
    ("patient_id,age,bmi\nP1,70,25\n", r"column 'bmi' is not a covariate field"),
    ("id,age\nP1,70\n", r"no 'patient_id' column"),
    ("patient_id,age,age\nP1,70,70\n", r"appears twice"),
    ("patient_id,age\nP1,70,12\n", r"row 2: more cells than the header"),
    ("patient_id,age\n,70\n", r"row 2: no patient_id"),
    ("", r"is empty"),
])
def test_csv_validation_names_the_row_and_imports_nothing(proj, tmp_path, text, match):
    cov.set_values(proj, "P1", {"age": 50, "sex": "male"})
    before = cov.table(proj)
    with pytest.raises(cov.CovariateError, match=match) as err:
        cov.import_csv(proj, _write(tmp_path / "bad.csv", text))
    assert "\n" not in str(err.value)
    if text.count("\n") > 1 and "patient_id" in text:
        assert str(err.value).endswith("nothing was imported") or "column" in str(err.value)
    assert cov.table(proj) == before                         # nothing half-imported


def test_errors_never_repeat_a_value(proj, tmp_path):
    with pytest.raises(cov.CovariateError) as err:
        cov.import_csv(proj, _write(tmp_path / "bad.csv", "patient_id,age,sex\nP1,999,female\nP2,40,xylophone\n"))
    assert "999" not in str(err.value) and "xylophone" not in str(err.value)
    assert "row 2" in str(err.value) and "row 3" in str(err.value)


def test_non_utf8_and_missing_files(proj, tmp_path):
    with pytest.raises(cov.CovariateError, match="not UTF-8"):
        cov.import_csv(proj, _write(tmp_path / "latin.csv", "patient_id,sex\nP1,männlich\n", "latin-1"))
    with pytest.raises(cov.CovariateError, match="no such file"):
        cov.import_csv(proj, tmp_path / "nope.csv")


# ---------------------------------------------------------------- CLI
def test_cli_import_export_define_and_errors(proj, tmp_path, capsys, caplog):
    root = proj.root
    caplog.set_level(logging.DEBUG)
    good = _write(tmp_path / "in.csv", GOOD.replace("anticoagulation\n", "anticoagulation,lvef\n", 1)
                  .replace("yes,no,yes\n", "yes,no,yes,45\n"))
    rc = main(["covariates", str(root), "--import", str(good), "--define", "lvef:number:0-100"])
    out, err = capsys.readouterr()
    assert rc == 0 and "3 patients" in out and "lvef" in out
    assert "71" not in out + err and "paroxysmal" not in out + err        # values are not printed
    assert main(["covariates", str(root)]) == 0
    listing = capsys.readouterr().out
    assert "cha2ds2_vasc" in listing and "3/4" in listing and "lvef" in listing
    exp = tmp_path / "out.csv"
    assert main(["covariates", str(root), "--export", str(exp)]) == 0
    assert exp.read_text().splitlines()[1].startswith("P1,71,female")
    bad = _write(tmp_path / "bad.csv", "patient_id,age\nP1,70\nP2,-3\n")
    assert main(["covariates", str(root), "--import", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "row 3" in err and "nothing was imported" in err
    assert main(["covariates", str(root), "--define", "lvef:number:0-50"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["covariates", str(tmp_path / "nothing"), "--export", str(exp)]) == 2
    logged = " ".join(r.getMessage() for r in caplog.records)
    assert "paroxysmal" not in logged and "64.5" not in logged               # never in logs
    with Project.open(root) as p:
        assert cov.get_values(p, "P2")["age"] == 64.5


def test_comment_lines_keep_the_row_numbers_and_unknown_rows_can_be_skipped(proj, tmp_path):
    text = "# synthetic\n# second comment\npatient_id,age\nP1,70\nP9,60\nP2,200\n"
    with pytest.raises(cov.CovariateError, match=r"row 5: unknown patient ID 'P9'.*in row 6"):
        cov.import_csv(proj, _write(tmp_path / "c.csv", text))
    with pytest.raises(cov.CovariateError, match=r"^c.csv row 6 \(patient P2\): age is out of range"):
        cov.import_csv(proj, _write(tmp_path / "c.csv", text), skip_unknown=True)
    s = cov.import_csv(proj, _write(tmp_path / "c.csv", text.replace("200", "61")), skip_unknown=True,
                       settings={"flag": {"x": 1}})
    assert (s.rows, s.skipped_rows) == (2, 1) and proj.get_setting("flag") == {"x": 1}


def test_the_demo_gets_its_synthetic_covariates_once(tmp_path):
    from pathlib import Path

    from laa_core.cohort import demo

    shipped = Path(demo.__file__).resolve().parents[2] / "resources" / "demo"
    src = tmp_path / "shipped"
    with Project.create(src) as p:                          # a stand-in for the shipped demo folder
        for i in range(1, 4):
            p.add_patient(f"LAA-{i:04d}")
    (src / cov.DEMO_FILE).write_bytes((shipped / cov.DEMO_FILE).read_bytes())
    copy = demo.demo_project_path(data_dir=tmp_path / "user", source=src)
    with Project.open(copy) as p:
        assert p.get_setting(cov.SYNTHETIC_SETTING) == {"file": cov.DEMO_FILE}
        assert cov.counts(p)["prior_stroke_tia"] == 3 and cov.get_values(p, "LAA-0001")["age"] == 80.0
        cov.set_values(p, "LAA-0001", {"age": 81})          # the user's edit of the copy ...
    assert demo.demo_project_path(data_dir=tmp_path / "user", source=src) == copy
    with Project.open(copy) as p:
        assert cov.get_values(p, "LAA-0001")["age"] == 81.0  # ... survives reopening the demo
    with Project.open(src) as p:                             # the shipped project is never written
        assert cov.counts(p)["age"] == 0 and p.get_setting(cov.SYNTHETIC_SETTING) is None


def test_the_shipped_synthetic_file_is_marked_and_matches_the_demo():
    from pathlib import Path

    from laa_core.cohort.demo import shipped_demo_dir

    path = shipped_demo_dir() / cov.DEMO_FILE
    text = path.read_text()
    assert text.startswith("# SYNTHETIC")
    ids = [line.split(",")[0] for line in text.splitlines() if line and not line.startswith("#")][1:]
    assert len(ids) == 20 and ids[0] == "LAA-0001"
    if (Path(shipped_demo_dir()) / "project.sqlite").is_file():
        import shutil
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            shutil.copy(shipped_demo_dir() / "project.sqlite", Path(d) / "project.sqlite")
            with Project.open(d) as p:                        # every row is a demo patient
                assert set(ids) <= set(p.patient_ids())
                s = cov.import_csv(p, path)
                assert s.rows == 20 and s.skipped_rows == 0


def test_cli_stats(proj, tmp_path, capsys):
    assert main(["covariates", str(proj.root), "--stats"]) == 2
    assert "no clustering" in capsys.readouterr().err
    cov.import_csv(proj, _write(tmp_path / "in.csv", GOOD))
    proj.save_clustering({"labels": {"P1": 1, "P2": 1, "P3": 2, "P4": 2}})
    assert main(["covariates", str(proj.root), "--stats"]) == 0
    out = capsys.readouterr().out
    assert "cluster 1 (n=2)" in out and "Prior stroke/TIA: yes" in out and "Fisher's exact test" in out
    assert "1/2 (50%)" in out and "not fitted" in out and "A p-value is" in out
    assert "P1" not in out                                   # totals only, no patient
