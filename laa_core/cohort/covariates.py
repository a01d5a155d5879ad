"""Per-patient clinical covariates: built-in fields, user-defined fields, CSV import and export.

The values live in tables of their own in the project database (a feature schema, see
``FEATURE_SCHEMAS`` in :mod:`laa_core.cohort.store`):

- ``covariate_fields``: the user-defined fields (the built-in ones, :data:`BUILTIN_FIELDS`, are
  defined here in code and need no row);
- ``covariates``: one row per (patient, field) that has a value. A field without a row has no
  data for that patient ("not recorded"); there is no special missing code.

Kinds of field: ``number`` (a float, optionally whole, within ``[lo, hi]``), ``yesno``
(True/False) and ``category`` (one of a fixed list of levels).

Clinical values are sensitive: nothing in this module logs a value, and error messages name the
row, the patient ID and the field but never repeat the value. Reports show covariates only when
asked (see :mod:`laa_core.report.covariates`).

CSV (``laa-studio covariates DIR --import FILE.csv`` / ``--export FILE.csv``): a header row with
``patient_id`` and one column per field (by field name); ``,``, ``;`` or tab separated; UTF-8
(Excel's BOM accepted). Yes/no cells: yes/no, y/n, true/false, 1/0. Categories: a level name in
any letter case. An empty cell (or ``NA``) means "not recorded" and clears a stored value; a
column that is absent leaves its field untouched, as does a patient without a row. Every row is
checked before anything is written; one bad row and nothing is imported (one transaction).
"""
from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass, field as dc_field
from datetime import datetime, timezone
from pathlib import Path

from laa_core.cohort.store import ProjectError

KINDS = ("number", "yesno", "category")
ID_COLUMN = "patient_id"
#: Cell texts that mean "not recorded" (compared in lower case, stripped).
MISSING = ("", "na", "n/a", "nan", "none", "unknown", "-")
_YES = ("yes", "y", "true", "1")
_NO = ("no", "n", "false", "0")
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,39}$")
#: Most problems listed in one import error (the first is spelled out, the rest counted by row).
MAX_PROBLEMS = 20


class CovariateError(ProjectError):
    """A covariate request or file that cannot be used; the message names the row and field."""


@dataclass(frozen=True)
class Field:
    """One clinical field. ``lo``/``hi``: the allowed range of a number (inclusive, in ``unit``)."""

    name: str
    kind: str
    label: str
    unit: str | None = None
    lo: float | None = None
    hi: float | None = None
    integer: bool = False
    categories: tuple[str, ...] = ()
    aliases: dict = dc_field(default_factory=dict, compare=False, hash=False)
    builtin: bool = False

    def describe(self) -> str:
        """What a valid value looks like, for messages and the GUI ("a whole number 0 to 9")."""
        if self.kind == "yesno":
            return "yes or no"
        if self.kind == "category":
            return "one of " + ", ".join(self.categories)
        what = "a whole number" if self.integer else "a number"
        if self.lo is not None and self.hi is not None:
            what += f" from {_num(self.lo)} to {_num(self.hi)}"
        elif self.lo is not None:
            what += f" of at least {_num(self.lo)}"
        elif self.hi is not None:
            what += f" of at most {_num(self.hi)}"
        return what + (f" ({self.unit})" if self.unit else "")


def _num(x: float) -> str:
    return f"{x:g}"


#: The built-in fields, in display order. CHA2DS2-VASc: 0-9 points.
BUILTIN_FIELDS: tuple[Field, ...] = (
    Field("age", "number", "Age", unit="years", lo=0, hi=120, builtin=True),
    Field("sex", "category", "Sex", categories=("female", "male"), aliases={"f": "female", "m": "male"},
          builtin=True),
    Field("af_type", "category", "AF type", categories=("paroxysmal", "persistent", "permanent"), builtin=True),
    Field("cha2ds2_vasc", "number", "CHA2DS2-VASc", unit="points", lo=0, hi=9, integer=True, builtin=True),
    Field("prior_stroke_tia", "yesno", "Prior stroke/TIA", builtin=True),
    Field("laa_thrombus", "yesno", "LAA thrombus or sludge", builtin=True),
    Field("anticoagulation", "yesno", "Anticoagulation", builtin=True),
)
BUILTIN_NAMES = tuple(f.name for f in BUILTIN_FIELDS)

# ---------------------------------------------------------------- schema (feature tables)
SCHEMA_NAME = "covariates"
SCHEMA_MIGRATIONS = [
    """
    CREATE TABLE covariate_fields (
        name TEXT PRIMARY KEY,
        kind TEXT NOT NULL CHECK (kind IN ('number', 'yesno', 'category')),
        label TEXT NOT NULL,
        unit TEXT,
        lo REAL,
        hi REAL,
        integer INTEGER NOT NULL DEFAULT 0,
        categories TEXT NOT NULL DEFAULT '[]',
        position INTEGER NOT NULL
    );
    CREATE TABLE covariates (
        patient_id TEXT NOT NULL REFERENCES patients(id) ON DELETE CASCADE,
        field TEXT NOT NULL,
        value NOT NULL,
        updated TEXT NOT NULL,
        PRIMARY KEY (patient_id, field)
    );
    CREATE INDEX covariates_field ON covariates(field)
    """,
]


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _has_tables(project) -> bool:
    """False only for a read-only project written before the covariate tables existed (it has none)."""
    return bool(project._q("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'covariates'"))


# ---------------------------------------------------------------- fields
def fields(project) -> list[Field]:
    """Every field of ``project``: the built-in ones, then the user-defined ones (order of definition)."""
    if not _has_tables(project):
        return list(BUILTIN_FIELDS)
    user = [Field(r["name"], r["kind"], r["label"], unit=r["unit"], lo=r["lo"], hi=r["hi"],
                  integer=bool(r["integer"]), categories=tuple(json.loads(r["categories"])))
            for r in project._q("SELECT * FROM covariate_fields ORDER BY position")]
    return list(BUILTIN_FIELDS) + user


def get_field(project, name: str) -> Field:
    for f in fields(project):
        if f.name == name:
            return f
    raise CovariateError(f"no covariate field {name!r}; the project's fields are "
                         + ", ".join(f.name for f in fields(project)))


def make_field(name: str, kind: str, label: str | None = None, unit: str | None = None, lo=None, hi=None,
               integer: bool = False, categories=()) -> Field:
    """A checked user-defined :class:`Field` (not stored; see :func:`define_field`)."""
    name = str(name).strip()
    if not _NAME_RE.match(name):
        raise CovariateError(f"field name {name!r} is not allowed: use lower-case letters, digits and '_' "
                             "(at most 40 characters, starting with a letter), e.g. lvef_percent")
    if name == ID_COLUMN:
        raise CovariateError(f"{ID_COLUMN!r} is the CSV's key column, not a field name")
    if kind not in KINDS:
        raise CovariateError(f"field {name}: kind {kind!r} is not one of {', '.join(KINDS)}")
    cats: tuple[str, ...] = ()
    if kind == "category":
        cats = tuple(str(c).strip() for c in categories)
        if len(cats) < 2 or any(not c for c in cats):
            raise CovariateError(f"field {name}: a category field needs at least two non-empty levels")
        if len({c.lower() for c in cats}) != len(cats):
            raise CovariateError(f"field {name}: two levels differ only in letter case")
        if any(c.lower() in MISSING for c in cats):
            raise CovariateError(f"field {name}: a level cannot be one of the 'not recorded' words "
                                 f"({', '.join(repr(m) for m in MISSING if m)})")
    elif categories:
        raise CovariateError(f"field {name}: only category fields have levels")
    lo = None if lo is None else float(lo)
    hi = None if hi is None else float(hi)
    if kind != "number" and (lo is not None or hi is not None or integer):
        raise CovariateError(f"field {name}: only number fields have a range or 'whole number'")
    if (lo is not None and not math.isfinite(lo)) or (hi is not None and not math.isfinite(hi)):
        raise CovariateError(f"field {name}: the range must be finite numbers")
    if lo is not None and hi is not None and lo > hi:
        raise CovariateError(f"field {name}: the range {lo:g} to {hi:g} is empty")
    return Field(name, kind, (label or name).strip(), unit=unit or None, lo=lo, hi=hi, integer=bool(integer),
                 categories=cats)


def parse_field_spec(spec: str) -> Field:
    """A field from the CLI's ``NAME:KIND[:DETAIL]`` text.

    ``lvef:number:0-100`` (range; ``0-`` or ``-100`` for one bound), ``lvef:number``,
    ``nyha:number:1-4:int`` (whole numbers), ``smoker:yesno``, ``rhythm:category:sinus|af|flutter``.
    """
    parts = [p.strip() for p in str(spec).split(":")]
    if len(parts) < 2:
        raise CovariateError(f"field definition {spec!r}: write NAME:KIND[:DETAIL], e.g. lvef:number:0-100, "
                             "smoker:yesno or rhythm:category:sinus|af")
    name, kind, rest = parts[0], parts[1], parts[2:]
    if kind == "category":
        if len(rest) != 1:
            raise CovariateError(f"field definition {spec!r}: list the levels as A|B|C")
        return make_field(name, kind, categories=rest[0].split("|"))
    if kind == "number":
        lo = hi = None
        integer = False
        for r in rest:
            if r in ("int", "integer", "whole"):
                integer = True
                continue
            m = re.fullmatch(r"(-?[\d.]+)?-(-?[\d.]+)?", r)
            if not m or r == "-":
                raise CovariateError(f"field definition {spec!r}: the range must look like 0-100 (or 0- / -100)")
            try:
                lo = None if m.group(1) is None else float(m.group(1))
                hi = None if m.group(2) is None else float(m.group(2))
            except ValueError:
                raise CovariateError(f"field definition {spec!r}: the range must look like 0-100") from None
        return make_field(name, kind, lo=lo, hi=hi, integer=integer)
    if rest:
        raise CovariateError(f"field definition {spec!r}: a {kind} field takes no detail")
    return make_field(name, kind)


def _insert_field(c, f: Field, existing: list[Field]) -> None:
    old = next((x for x in existing if x.name == f.name), None)
    if old is not None:
        if old == f or (old.builtin is False and _same_definition(old, f)):
            return
        raise CovariateError(f"a field {f.name!r} already exists ({old.kind}, {old.describe()}); "
                             "choose another name or remove it first")
    pos = c.execute("SELECT COALESCE(MAX(position), 0) + 1 FROM covariate_fields").fetchone()[0]
    c.execute("INSERT INTO covariate_fields (name, kind, label, unit, lo, hi, integer, categories, position) "
              "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
              (f.name, f.kind, f.label, f.unit, f.lo, f.hi, int(f.integer), json.dumps(list(f.categories)), pos))


def _same_definition(a: Field, b: Field) -> bool:
    return (a.kind, a.lo, a.hi, a.integer, a.categories) == (b.kind, b.lo, b.hi, b.integer, b.categories)


def define_field(project, f: Field) -> Field:
    """Store a user-defined field (a :class:`Field` from :func:`make_field`/:func:`parse_field_spec`).

    Defining the same field again is a no-op; a different definition under a taken name is an error.
    """
    if not isinstance(f, Field):
        raise CovariateError("define_field needs a Field (see make_field)")
    with project._tx() as c:
        _insert_field(c, f, fields(project))
    return get_field(project, f.name)


def remove_field(project, name: str) -> int:
    """Delete a user-defined field and all its values; returns how many values went."""
    f = get_field(project, name)
    if f.builtin:
        raise CovariateError(f"{name!r} is a built-in field and cannot be removed (leave it empty instead)")
    with project._tx() as c:
        n = c.execute("DELETE FROM covariates WHERE field = ?", (name,)).rowcount
        c.execute("DELETE FROM covariate_fields WHERE name = ?", (name,))
    return int(n)


# ---------------------------------------------------------------- values
def parse_value(f: Field, text, decimal_comma: bool = False):
    """The value of ``text`` (a cell, or a Python value) for field ``f``; None for "not recorded".

    Raises ValueError with a sentence that says what is allowed (without repeating the value).
    Returns a float (number), a bool (yesno) or the canonical level name (category).
    """
    if text is None:
        return None
    if isinstance(text, bool):
        if f.kind != "yesno":
            raise ValueError(f"must be {f.describe()}")
        return text
    if isinstance(text, (int, float)) and f.kind == "number":
        x = float(text)
    else:
        s = str(text).strip()
        if s.lower() in MISSING:
            return None
        if f.kind == "yesno":
            if s.lower() in _YES:
                return True
            if s.lower() in _NO:
                return False
            raise ValueError("must be yes or no (or y/n, true/false, 1/0)")
        if f.kind == "category":
            low = s.lower()
            for level in f.categories:
                if level.lower() == low:
                    return level
            if low in f.aliases:
                return f.aliases[low]
            raise ValueError(f"is not {f.describe()}")
        if decimal_comma:
            s = s.replace(",", ".")
        try:
            x = float(s)
        except ValueError:
            raise ValueError(f"must be {f.describe()}") from None
    if not math.isfinite(x):
        raise ValueError(f"must be {f.describe()}")
    if f.integer and x != round(x):
        raise ValueError(f"must be {f.describe()}")
    if (f.lo is not None and x < f.lo) or (f.hi is not None and x > f.hi):
        raise ValueError(f"is out of range: must be {f.describe()}")
    return float(round(x)) if f.integer else x


def _to_db(f: Field, value):
    if f.kind == "yesno":
        return int(bool(value))
    return value


def _from_db(f: Field, raw):
    if f.kind == "yesno":
        return bool(raw)
    if f.kind == "number":
        return float(raw)
    return str(raw)


def set_values(project, pid: str, values: dict) -> None:
    """Set (or clear, with None / an empty text) some fields of one patient, in one transaction.

    ``values``: ``{field name: value or cell text}``. Every value is checked first; an invalid one
    raises CovariateError naming the field and nothing is written.
    """
    project._require(pid)
    by_name = {f.name: f for f in fields(project)}
    rows = []
    for name, raw in values.items():
        if name not in by_name:
            raise CovariateError(f"no covariate field {name!r}")
        try:
            rows.append((by_name[name], parse_value(by_name[name], raw)))
        except ValueError as exc:
            raise CovariateError(f"{by_name[name].label} {exc}") from None
    now = _now()
    with project._tx() as c:
        for f, v in rows:
            _write(c, pid, f, v, now)


def _write(c, pid: str, f: Field, value, now: str) -> None:
    if value is None:
        c.execute("DELETE FROM covariates WHERE patient_id = ? AND field = ?", (pid, f.name))
    else:
        c.execute("INSERT OR REPLACE INTO covariates (patient_id, field, value, updated) VALUES (?, ?, ?, ?)",
                  (pid, f.name, _to_db(f, value), now))


def get_values(project, pid: str) -> dict:
    """``{field name: value}`` of one patient (only the fields it has data for)."""
    project._require(pid)
    return table(project, [pid]).get(pid, {})


def table(project, ids=None) -> dict[str, dict]:
    """``{patient ID: {field name: value}}`` for ``ids`` (default: every patient; all get a dict)."""
    by_name = {f.name: f for f in fields(project)}
    ids = list(project.patient_ids() if ids is None else ids)
    out: dict[str, dict] = {pid: {} for pid in ids}
    if not _has_tables(project):
        return out
    for r in project._q("SELECT patient_id, field, value FROM covariates"):
        if r[0] in out and r[1] in by_name:
            out[r[0]][r[1]] = _from_db(by_name[r[1]], r[2])
    return out


def counts(project) -> dict[str, int]:
    """``{field name: number of patients with a value}`` over every field (0 included)."""
    n = {f.name: 0 for f in fields(project)}
    for r in (project._q("SELECT field, COUNT(*) FROM covariates GROUP BY field") if _has_tables(project) else []):
        if r[0] in n:
            n[r[0]] = int(r[1])
    return n


def format_value(f: Field, value) -> str:
    """A value as a CSV cell / table text ("" when not recorded)."""
    if value is None:
        return ""
    if f.kind == "yesno":
        return "yes" if value else "no"
    if f.kind == "number":
        return f"{value:g}" if f.integer else f"{value:.6g}"
    return str(value)


# ---------------------------------------------------------------- CSV
@dataclass
class ImportSummary:
    rows: int
    values_set: int
    values_cleared: int
    columns: list[str]
    defined: list[str]
    skipped_rows: int = 0


def _read_csv(path: Path) -> tuple[list[str], list[list[str]], str]:
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise CovariateError(f"{path}: no such file") from None
    except OSError as exc:
        raise CovariateError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise CovariateError(f"{Path(path).name} is not UTF-8 text; save it as 'CSV UTF-8' and import again") from None
    lines = text.splitlines(keepends=True)
    skipped = 0
    while skipped < len(lines) and lines[skipped].lstrip().startswith("#"):   # leading comment lines
        skipped += 1
    text = "".join(lines[skipped:])
    if not text.strip():
        raise CovariateError(f"{Path(path).name} is empty; it needs a header row with {ID_COLUMN} and field names")
    first = text.splitlines()[0]
    delim = max((",", ";", "\t"), key=first.count)
    try:
        rows = list(csv.reader(io.StringIO(text, newline=""), delimiter=delim))
    except csv.Error as exc:
        raise CovariateError(f"{Path(path).name} is not a readable CSV file ({exc})") from None
    header = [h.strip() for h in rows[0]]
    return header, rows[1:], delim, skipped


def import_csv(project, path, define=(), skip_unknown: bool = False, settings: dict | None = None) -> ImportSummary:
    """Import covariates from a CSV file keyed by patient ID; all or nothing (one transaction).

    ``define``: user fields (:class:`Field`) to define in the same transaction (their columns may
    then appear in the file). ``skip_unknown``: ignore rows of patients not in the project instead
    of refusing the file. ``settings``: project settings written in the same transaction. Lines
    starting with ``#`` before the header are comments. Raises CovariateError naming the first bad
    row (spreadsheet numbering: the file's first line is row 1) and how many more there are.
    """
    path = Path(path)
    header, body, delim, skipped = _read_csv(path)
    name = path.name
    known = fields(project)
    by_name = {f.name: f for f in known}
    new_fields = []
    for f in define:
        if f.name in by_name and not _same_definition(by_name[f.name], f):
            raise CovariateError(f"a field {f.name!r} already exists ({by_name[f.name].describe()}); "
                                 "choose another name")
        if f.name not in by_name:
            new_fields.append(f)
            by_name[f.name] = f
    lowered = [h.lower() for h in header]
    if ID_COLUMN not in lowered:
        raise CovariateError(f"{name}: the header row has no {ID_COLUMN!r} column (it has: "
                             f"{', '.join(header[:8]) or 'nothing'})")
    id_col = lowered.index(ID_COLUMN)
    cols = []
    for j, h in enumerate(header):
        if j == id_col or (not h and all(j >= len(r) or not r[j].strip() for r in body)):
            continue
        if h not in by_name and h.lower() not in by_name:
            raise CovariateError(f"{name}: column {h!r} is not a covariate field; define it first (Add field… "
                                 f"in the Covariates page, or --define {h.lower() or 'name'}:number) or remove "
                                 "the column. Fields: " + ", ".join(by_name))
        f = by_name.get(h) or by_name[h.lower()]
        if any(f is g for _, g in cols):
            raise CovariateError(f"{name}: column {f.name!r} appears twice in the header")
        cols.append((j, f))
    ids = set(project.patient_ids())
    problems: list[tuple[int, str]] = []
    seen: dict[str, int] = {}
    writes = []
    skipped_rows = 0
    for i, row in enumerate(body, start=2 + skipped):  # spreadsheet row numbers: the header is row 1 + skipped
        if not any(cell.strip() for cell in row):
            continue
        if len(row) > len(header) and any(cell.strip() for cell in row[len(header):]):
            problems.append((i, f"row {i}: more cells than the header has columns"))
            continue
        pid = row[id_col].strip() if id_col < len(row) else ""
        if not pid:
            problems.append((i, f"row {i}: no {ID_COLUMN}"))
            continue
        if pid not in ids and skip_unknown:
            skipped_rows += 1
            continue
        if pid not in ids:
            problems.append((i, f"row {i}: unknown patient ID {pid!r} (not in this project)"))
            continue
        if pid in seen:
            problems.append((i, f"row {i}: patient {pid!r} already appears in row {seen[pid]}"))
            continue
        seen[pid] = i
        for j, f in cols:
            if j >= len(row):  # a row cut short: its missing cells keep the stored values (",," clears)
                continue
            cell = row[j]
            try:
                value = parse_value(f, cell, decimal_comma=delim != ",")
            except ValueError as exc:
                problems.append((i, f"row {i} (patient {pid}): {f.name} {exc}"))
                continue
            writes.append((pid, f, value))
    if problems:
        first = problems[0][1]
        more = problems[1:MAX_PROBLEMS]
        tail = ""
        if more:
            rows = sorted({r for r, _ in problems[1:]})
            tail = (f" ({len(problems) - 1} more problem{'s' if len(problems) > 2 else ''}, in row"
                    f"{'s' if len(rows) > 1 else ''} {', '.join(map(str, rows[:MAX_PROBLEMS]))}"
                    f"{', ...' if len(rows) > MAX_PROBLEMS else ''})")
        raise CovariateError(f"{name} {first}{tail}; nothing was imported")
    now = _now()
    n_set = n_clear = 0
    with project._tx() as c:
        current = fields(project)
        for f in new_fields:
            _insert_field(c, f, current)
        for pid, f, value in writes:
            _write(c, pid, f, value, now)
            n_set += value is not None
            n_clear += value is None
        for key, value in (settings or {}).items():
            c.execute("INSERT OR REPLACE INTO settings (key, value) VALUES (?, ?)", (key, json.dumps(value)))
    return ImportSummary(rows=len(seen), values_set=n_set, values_cleared=n_clear,
                         columns=[f.name for _, f in cols], defined=[f.name for f in new_fields],
                         skipped_rows=skipped_rows)


def export_csv(project, path, field_names=None, force: bool = False) -> int:
    """Write every patient's covariates to ``path`` (CSV, UTF-8, one row per patient, empty cells for
    "not recorded"); an export of a project without values is a template to fill in. Returns rows.

    ``field_names``: the columns (default: every field). The file is written atomically; an
    existing file is replaced only with ``force``, and never one of a project's own files.
    """
    from laa_core.cohort.store import protected_paths
    from laa_core.io.files import export_file

    fs = fields(project)
    if field_names is not None:
        by_name = {f.name: f for f in fs}
        missing = [n for n in field_names if n not in by_name]
        if missing:
            raise CovariateError(f"no covariate field {missing[0]!r}; fields: {', '.join(by_name)}")
        fs = [by_name[n] for n in field_names]
    data = table(project)
    buf = io.StringIO(newline="")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([ID_COLUMN] + [f.name for f in fs])
    for pid, vals in data.items():
        w.writerow([pid] + [format_value(f, vals.get(f.name)) for f in fs])
    path = Path(path)
    try:
        export_file(path, lambda p: Path(p).write_text(buf.getvalue(), encoding="utf-8"), force=force,
                    protected=protected_paths(project.root, out=path))
    except OSError as exc:
        raise CovariateError(f"cannot write {path} ({exc.strerror or exc})") from None
    return len(data)


# ---------------------------------------------------------------- the demo's synthetic file
#: The synthetic covariates shipped beside the demo project (resources/demo).
DEMO_FILE = "covariates_synthetic.csv"
#: Project setting that marks a project's covariates as synthetic (reports and the GUI say so).
SYNTHETIC_SETTING = "covariates_synthetic"


def load_synthetic_demo(root, csv_path) -> ImportSummary | None:
    """Load the demo's synthetic covariates into the project at ``root`` once (marking them synthetic).

    Does nothing (returns None) when the file is missing or the project already has covariates or
    the mark: a user's own edits of the demo are kept. Rows of patients the demo lacks are skipped.
    """
    from laa_core.cohort.store import Project

    csv_path = Path(csv_path)
    if not csv_path.is_file():
        return None
    with Project.open(root) as project:
        if project.get_setting(SYNTHETIC_SETTING) or project._q("SELECT 1 FROM covariates LIMIT 1"):
            return None
        return import_csv(project, csv_path, skip_unknown=True,
                          settings={SYNTHETIC_SETTING: {"file": csv_path.name}})
