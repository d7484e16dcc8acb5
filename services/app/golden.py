"""The golden folder of ``pbdlab regress``, and the comparison of values against it.

A golden folder holds ``golden.json`` (what the pipeline made of some raw recordings: the
raw files' sha256 and every metric's values) and ``tolerances.json`` (per kind of metric,
how far a value may move; human-editable). A metric is a small table: named columns, one
row per channel, cycle, tick or pose (rows may carry labels and times, s, so that a
divergence can be named), cells numbers, ``null`` (NaN, or "none" as in a drift without end
taps), strings or booleans. Numbers pass when ``|got − golden| ≤ atol + rtol·|golden|``
(numpy's ``isclose``); strings, booleans and the row labels must be equal.

Everything here is pure: dicts and lists in, results out; reading and writing the two files
is at the end of the module.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import numpy as np

from learning.errors import PbdlabError

__all__ = ["DEFAULT_TOLERANCES", "GOLDEN", "TOLERANCES", "Golden", "GoldenError", "Metric",
           "MetricResult", "Tolerance", "Tolerances", "compare", "failed", "junit_xml",
           "read_golden", "read_tolerances", "skipped", "tolerances_json", "write_golden",
           "write_tolerances"]

GOLDEN = "golden.json"
TOLERANCES = "tolerances.json"
FORMAT = "pbdlab-golden"
VERSION = 1
ROW_TIME_ATOL_S = 1e-6  # row times are grid or stamp times: closer than this is the same row

Cell = float | int | str | bool | None


class GoldenError(PbdlabError):
    """A golden folder that cannot be used: missing, malformed, or not matching the request."""


@dataclass(frozen=True)
class Tolerance:
    """How far a metric's numbers may move: ``|got − golden| ≤ atol + rtol·|golden|``."""

    atol: float
    rtol: float
    why: str = ""

    @property
    def exact(self) -> bool:
        return self.atol == 0.0 and self.rtol == 0.0

    def text(self, unit: str = "") -> str:
        if self.exact:
            return "exact"
        u = f" {unit}" if unit else ""
        return f"tol {self.atol:g}{u} + {self.rtol:g}·|golden|"


_EXACT = Tolerance(0.0, 0.0, "exact by definition")

# Kinds of metric and their defaults; ``pbdlab regress record`` writes these into the
# golden's tolerances.json, where they may be edited. The reason for each is kept beside it.
DEFAULT_TOLERANCES: dict[str, Tolerance] = {
    "align.params": Tolerance(0.0, 0.0, "the alignment's parameters: a changed one is a "
                              "changed pipeline, whatever it does to the numbers"),
    "align.offset_s": Tolerance(1e-6, 0.0, "clock offsets come from pulse fits on the device "
                                "stamps, which replay carries byte for byte: the same code "
                                "gives them to ~1e-15 s. 1 µs is 1/10 000 of a 100 Hz tick "
                                "and 1/1000 of the F/T period, far below the fit's own σ "
                                "(~0.1 ms), so rounding passes and any change of method fails"),
    "align.drift_ppm": Tolerance(1e-3, 0.0, "1e-3 ppm = 1e-9 in rate: 20 ns over a 20 s trial"),
    "align.segments": Tolerance(1e-6, 0.0, "cycle bounds are 100 Hz grid times, 10 ms apart: "
                                "1 µs means the same sample, a shift by one tick fails"),
    "align.cycles": Tolerance(1e-9, 1e-9, "the cycles {s rad, τ N·m, F N} that training reads: "
                              "deterministic resampling and zero-phase filtering; 1e-9 leaves "
                              "room for summation order only (a changed cut-off moves them "
                              "by ~1e-3)"),
    "bottle.clusters": Tolerance(0.0, 0.0, "a cycle's module is a label"),
    "bottle.loglik": Tolerance(1e-9, 1e-9, "mean forward log-likelihood per tick, nats: closed "
                               "form on fixed inputs"),
    "run.commands": Tolerance(1e-9, 0.0, "the controller is deterministic: the same model and "
                              "recorded states give the same (τ N·m, F N) to the last bits"),
    "run.responsibilities": Tolerance(1e-9, 0.0, "as the commands: λ in [0, 1]"),
    "grasp.plans": Tolerance(1e-12, 1e-9, "closed-form planning (§3.2.3) on stored poses: "
                             "1e-9 relative, 1e-12 absolute for values near 0"),
    "grasp.components": Tolerance(0.0, 0.0, "the Gaussian chosen and whether the plan was "
                                  "projected are labels"),
    "boxes.motions": Tolerance(1e-9, 1e-9, "seeded sampling and averaging (Eq. 5.12): the "
                               "same seed gives the same angles, rad"),
    "boxes.recognized": Tolerance(0.0, 0.0, "the name of the nearest proto-symbol is a label"),
    "boxes.distances": Tolerance(1e-6, 1e-6, "a Baum-Welch fit runs to a convergence "
                                 "threshold, so a rounding difference can move its result "
                                 "by more than 1e-9; 1e-6 of a proto-symbol distance is "
                                 "still far below what tells primitives apart"),
}

# Kinds that are exact by definition and not in tolerances.json.
EXACT_KINDS = ("raw.sha256", "model.sha256", "recording.messages")


@dataclass(frozen=True)
class Tolerances:
    """Per kind, and per metric id (overrides)."""

    kinds: dict[str, Tolerance]
    metrics: dict[str, Tolerance] = field(default_factory=dict)

    def of(self, metric_id: str, kind: str) -> Tolerance:
        if kind in EXACT_KINDS:
            return _EXACT
        if metric_id in self.metrics:
            return self.metrics[metric_id]
        return self.kinds.get(kind) or DEFAULT_TOLERANCES.get(kind) or _EXACT


def _clean(v: Any) -> Cell:
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    if v is None or isinstance(v, str):
        return v
    raise TypeError(f"a metric cell must be a number, string, bool or None, got {v!r}")


@dataclass(frozen=True)
class Metric:
    """One golden value: ``values`` (rows × columns), rows optionally labelled and timed.

    ``id`` names it in the output (``b3c2_t2/align/offset_s``); ``kind`` picks its tolerance
    (``align.offset_s``); ``source`` is the raw file it comes from, if one.
    """

    id: str
    kind: str
    columns: tuple[str, ...]
    values: tuple[tuple[Cell, ...], ...]
    rows: tuple[str, ...] | None = None
    t_s: tuple[float, ...] | None = None
    unit: str = ""
    source: str | None = None

    @classmethod
    def table(cls, id: str, kind: str, columns: Sequence[str], values: Any, *,
              rows: Sequence[str] | None = None, t_s: Any = None, unit: str = "",
              source: str | None = None) -> Metric:
        """A metric from an array-like (n, len(columns)) or a list of rows."""
        vals = values.tolist() if isinstance(values, np.ndarray) else values
        table = tuple(tuple(_clean(c) for c in row) for row in vals)
        times = None if t_s is None else tuple(float(t) for t in np.asarray(t_s).tolist())
        return cls(id, kind, tuple(columns), table, None if rows is None else tuple(rows),
                   times, unit, source)

    @property
    def n_values(self) -> int:
        return sum(len(r) for r in self.values)

    def row_name(self, i: int) -> str:
        parts = []
        if self.rows is not None and i < len(self.rows):
            parts.append(self.rows[i])
        if self.t_s is not None and i < len(self.t_s):
            parts.append(f"t = {self.t_s[i]:.3f} s")
        return " ".join(parts) if parts else f"row {i}"

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"id": self.id, "kind": self.kind}
        if self.unit:
            out["unit"] = self.unit
        if self.source is not None:
            out["source"] = self.source
        out["columns"] = list(self.columns)
        if self.rows is not None:
            out["rows"] = list(self.rows)
        if self.t_s is not None:
            out["t_s"] = list(self.t_s)
        out["values"] = [list(r) for r in self.values]
        return out

    @classmethod
    def from_json(cls, d: Any, where: str) -> Metric:
        if not isinstance(d, dict):
            raise GoldenError(f"{where}: expected an object with id, kind, columns and values")
        for key, typ in (("id", str), ("kind", str), ("columns", list), ("values", list)):
            if not isinstance(d.get(key), typ):
                raise GoldenError(f"{where}: {key!r} missing or not a {typ.__name__}")
        where = f"{where} ({d['id']})"
        n_cols = len(d["columns"])
        rows = []
        for i, row in enumerate(d["values"]):
            if not isinstance(row, list) or len(row) != n_cols:
                raise GoldenError(f"{where}: values[{i}] is not a row of {n_cols} cells")
            for c in row:
                if not (c is None or isinstance(c, int | float | str | bool)):
                    raise GoldenError(f"{where}: values[{i}] holds {c!r}")
            rows.append(tuple(row))
        labels, times = d.get("rows"), d.get("t_s")
        checks: tuple[tuple[str, Any, type | tuple[type, ...]], ...] = (
            ("rows", labels, str), ("t_s", times, (int, float)))
        for key, val, of in checks:
            if val is not None and (not isinstance(val, list) or len(val) != len(rows)
                                    or not all(isinstance(v, of) for v in val)):
                raise GoldenError(f"{where}: {key!r} must be a list of {len(rows)} "
                                  f"{'labels' if key == 'rows' else 'times'}")
        return cls(d["id"], d["kind"], tuple(str(c) for c in d["columns"]), tuple(rows),
                   None if labels is None else tuple(labels),
                   None if times is None else tuple(float(t) for t in times),
                   str(d.get("unit", "")), d.get("source"))


# ------------------------------------------------------------------------------ comparison


@dataclass(frozen=True)
class MetricResult:
    """How one metric compared. ``status``: ``pass``, ``fail`` or ``skip``.

    ``max_abs``/``max_where``: the largest absolute error and where (numbers only);
    ``first_where``/``first_got``/``first_golden``: the first value out of tolerance in row
    order (for a time series, the earliest); ``message``: why a metric could not be compared.
    """

    id: str
    kind: str
    status: str
    tolerance: Tolerance
    unit: str = ""
    source: str | None = None
    n_values: int = 0
    n_over: int = 0
    max_abs: float | None = None
    max_where: str | None = None
    first_where: str | None = None
    first_got: Cell = None
    first_golden: Cell = None
    message: str | None = None

    @property
    def passed(self) -> bool:
        return self.status != "fail"

    def divergence(self) -> str:
        """Where this metric first departs from the golden, in words."""
        if self.message is not None and self.first_where is None:
            return self.message
        got, gold = _cell_text(self.first_got), _cell_text(self.first_golden)
        return f"{self.first_where}: {got} vs golden {gold}"

    def line(self) -> str:
        tol = self.tolerance.text(self.unit)
        if self.status == "skip":
            return f"SKIP {self.id}: {self.message}"
        if self.status == "pass":
            if self.max_abs is None or self.tolerance.exact:
                return f"PASS {self.id}: {_values(self.n_values)} identical"
            return (f"PASS {self.id}: {_values(self.n_values)}, max |Δ| "
                    f"{_num(self.max_abs)}{_unit(self.unit)} ({tol})")
        if self.first_where is None:
            return f"FAIL {self.id}: {self.message}"
        worst = ""
        if self.max_abs is not None and math.isfinite(self.max_abs) and self.max_abs > 0:
            worst = f"max |Δ| {_num(self.max_abs)}{_unit(self.unit)} at {self.max_where}; "
        if self.tolerance.exact:
            count = f" ({self.n_over} of {_values(self.n_values)} differ)" if self.n_over else ""
        else:
            count = (f" ({self.n_over} of {_values(self.n_values)} out of {tol})"
                     if self.n_over else f" ({tol})")
        return f"FAIL {self.id}: {worst}first divergence at {self.divergence()}{count}"

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "status": self.status,
                "source": self.source, "unit": self.unit,
                "atol": self.tolerance.atol, "rtol": self.tolerance.rtol,
                "values": self.n_values, "over_tolerance": self.n_over,
                "max_abs_error": self.max_abs, "max_abs_error_at": self.max_where,
                "first_divergence": None if self.status != "fail" else {
                    "at": self.first_where, "value": self.first_got,
                    "golden": self.first_golden, "message": self.message},
                "line": self.line()}


def _values(n: int) -> str:
    return f"{n} value{'' if n == 1 else 's'}"


def _num(x: float) -> str:
    return "inf" if not math.isfinite(x) else f"{x:.3g}"


def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""


def _cell_text(c: Cell) -> str:
    if c is None:
        return "null"
    if isinstance(c, float):
        return f"{c:.10g}"
    if c == "":
        return '""'
    return str(c)


def failed(golden: Metric, message: str, tolerance: Tolerance = _EXACT) -> MetricResult:
    """A metric that could not be produced or compared."""
    return MetricResult(golden.id, golden.kind, "fail", tolerance, golden.unit, golden.source,
                        golden.n_values, message=message)


def skipped(golden: Metric, message: str, tolerance: Tolerance = _EXACT) -> MetricResult:
    return MetricResult(golden.id, golden.kind, "skip", tolerance, golden.unit, golden.source,
                        golden.n_values, message=message)


def _is_number(c: Cell) -> bool:
    return c is None or (isinstance(c, int | float) and not isinstance(c, bool))


def _row_mismatch(golden: Metric, got: Metric) -> tuple[str, Cell, Cell] | None:
    """The first row whose label or time differs, or where one table ends early."""
    n = min(len(golden.values), len(got.values))
    for i in range(n):
        if golden.rows is not None and got.rows is not None and golden.rows[i] != got.rows[i]:
            return golden.row_name(i), got.rows[i], golden.rows[i]
        if golden.t_s is not None and got.t_s is not None and \
                abs(golden.t_s[i] - got.t_s[i]) > ROW_TIME_ATOL_S:
            label = f"{golden.rows[i]}, " if golden.rows is not None else ""
            return f"{label}row {i}", f"t = {got.t_s[i]:.3f} s", f"t = {golden.t_s[i]:.3f} s"
    if len(got.values) < len(golden.values):
        return (golden.row_name(n), f"{len(got.values)} rows (this row missing)",
                f"{len(golden.values)} rows")
    if len(got.values) > len(golden.values):
        return (got.row_name(n), f"{len(got.values)} rows (this row extra)",
                f"{len(golden.values)} rows")
    return None


def compare(golden: Metric, got: Metric, tolerance: Tolerance) -> MetricResult:
    """Compare ``got`` with ``golden`` cell by cell (see the module docstring)."""
    def result(**kw: Any) -> MetricResult:
        return MetricResult(golden.id, golden.kind, "fail" if kw.pop("fail") else "pass",
                            tolerance, golden.unit, golden.source, golden.n_values, **kw)

    if got.columns != golden.columns:
        return result(fail=True, first_where="columns", first_got=", ".join(got.columns),
                      first_golden=", ".join(golden.columns))
    mismatch = _row_mismatch(golden, got)
    if mismatch is not None:
        where, a, b = mismatch
        return result(fail=True, first_where=where, first_got=a, first_golden=b)
    n_rows, n_cols = len(golden.values), len(golden.columns)
    if n_rows == 0:
        return result(fail=False)
    over = np.zeros((n_rows, n_cols), dtype=bool)
    err = np.zeros((n_rows, n_cols))
    numeric = False
    for j in range(n_cols):
        gcol = [r[j] for r in golden.values]
        xcol = [r[j] for r in got.values]
        if all(_is_number(c) for c in gcol) and all(_is_number(c) for c in xcol):
            numeric = True
            g = np.array([np.nan if c is None else float(c) for c in gcol])  # type: ignore[arg-type]
            x = np.array([np.nan if c is None else float(c) for c in xcol])  # type: ignore[arg-type]
            both_nan = np.isnan(g) & np.isnan(x)
            e = np.where(both_nan, 0.0, np.abs(x - g))
            e = np.where(np.isnan(e), np.inf, e)
            err[:, j] = e
            over[:, j] = ~(e <= tolerance.atol + tolerance.rtol * np.nan_to_num(np.abs(g)))
        else:
            over[:, j] = [a != b or type(a) is not type(b) for a, b in zip(xcol, gcol,
                                                                           strict=True)]
    max_abs = max_where = None
    if numeric:
        wi, wj = np.unravel_index(int(np.argmax(err)), err.shape)
        max_abs = float(err[wi, wj])
        max_where = _cell_name(golden, int(wi), int(wj))
    if not over.any():
        return result(fail=False, max_abs=max_abs, max_where=max_where)
    i, j = (int(k) for k in np.argwhere(over)[0])
    return result(fail=True, n_over=int(over.sum()), max_abs=max_abs, max_where=max_where,
                  first_where=_cell_name(golden, i, j),
                  first_got=got.values[i][j], first_golden=golden.values[i][j])


def _cell_name(m: Metric, i: int, j: int) -> str:
    row = m.row_name(i)
    return row if len(m.columns) == 1 and m.rows is not None else f"{row}, {m.columns[j]}"


def junit_xml(results: Sequence[MetricResult], suite: str, time_s: float = 0.0) -> bytes:
    """JUnit XML: one testsuite, one testcase per metric (failure or skipped inside)."""
    failures = sum(r.status == "fail" for r in results)
    skips = sum(r.status == "skip" for r in results)
    root = ET.Element("testsuites", name="pbdlab regress", tests=str(len(results)),
                      failures=str(failures), errors="0", skipped=str(skips),
                      time=f"{time_s:.3f}")
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(results)),
                       failures=str(failures), errors="0", skipped=str(skips),
                       time=f"{time_s:.3f}")
    for r in results:
        case = ET.SubElement(ts, "testcase", classname=f"pbdlab.regress.{suite}", name=r.id,
                             time="0")
        if r.status == "fail":
            ET.SubElement(case, "failure", message=r.divergence(), type=r.kind).text = r.line()
        elif r.status == "skip":
            ET.SubElement(case, "skipped", message=r.message or "")
        else:
            ET.SubElement(case, "system-out").text = r.line()
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


# ---------------------------------------------------------------------------- the files


@dataclass(frozen=True)
class Golden:
    """golden.json read: raw files and models (paths resolved against the folder), the
    inputs the models were run on, the alignment parameters, and the metrics."""

    folder: Path
    raw: tuple[dict[str, Any], ...]
    models: tuple[dict[str, Any], ...]
    inputs: dict[str, Any]
    metrics: tuple[Metric, ...]
    created: dict[str, Any] = field(default_factory=dict)

    def path(self, entry: Mapping[str, Any]) -> Path:
        p = Path(str(entry["path"]))
        return p if p.is_absolute() else self.folder / p


def _require(d: Any, key: str, typ: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(d, dict) or not isinstance(d.get(key), typ):
        name = typ.__name__ if isinstance(typ, type) else " or ".join(t.__name__ for t in typ)
        raise GoldenError(f"{where}: {key!r} missing or not a {name}")
    return d[key]


def _load_json(path: Path, what: str) -> Any:
    if not path.parent.is_dir():
        raise GoldenError(f"{path.parent}: no such golden folder (make one with pbdlab "
                          f"regress record)")
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise GoldenError(f"{path}: missing; {path.parent} is not a golden folder (pbdlab "
                          f"regress record writes {what})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise GoldenError(f"{path}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise GoldenError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: "
                          f"{exc.msg})") from None


def read_golden(folder: Path) -> Golden:
    """golden.json of ``folder``, checked for form; one line naming the field otherwise."""
    folder = Path(folder)
    path = folder / GOLDEN
    doc = _load_json(path, GOLDEN)
    where = str(path)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise GoldenError(f"{where}: not a pbdlab golden (expected \"format\": \"{FORMAT}\")")
    if doc.get("version") != VERSION:
        raise GoldenError(f"{where}: version {doc.get('version')!r}, this pbdlab reads "
                          f"version {VERSION}")
    raw = _require(doc, "raw", list, where)
    for i, e in enumerate(raw):
        for key in ("name", "path", "sha256", "kind"):
            _require(e, key, str, f"{where}: raw[{i}]")
    models = _require(doc, "models", list, where)
    for i, e in enumerate(models):
        for key in ("kind", "path", "arrays_sha256"):
            _require(e, key, str, f"{where}: models[{i}]")
    inputs = _require(doc, "inputs", dict, where)
    metrics = tuple(Metric.from_json(m, f"{where}: metrics[{i}]")
                    for i, m in enumerate(_require(doc, "metrics", list, where)))
    ids = [m.id for m in metrics]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise GoldenError(f"{where}: metric {dup!r} appears twice")
    return Golden(folder, tuple(raw), tuple(models), inputs, metrics,
                  dict(doc.get("created", {})))


def _tolerance(d: Any, where: str) -> Tolerance:
    vals = []
    for key in ("atol", "rtol"):
        v = _require(d, key, (int, float), where)
        if isinstance(v, bool) or not (math.isfinite(v) and v >= 0):
            raise GoldenError(f"{where}: {key} must be a finite number ≥ 0, got {v!r}")
        vals.append(float(v))
    return Tolerance(vals[0], vals[1], str(d.get("why", "")))


def read_tolerances(folder: Path) -> Tolerances:
    """tolerances.json of ``folder``; kinds it leaves out take the defaults."""
    path = Path(folder) / TOLERANCES
    doc = _load_json(path, TOLERANCES)
    where = str(path)
    kinds = {k: _tolerance(v, f"{where}: kinds.{k}")
             for k, v in _require(doc, "kinds", dict, where).items()}
    overrides = doc.get("metrics", {})
    if not isinstance(overrides, dict):
        raise GoldenError(f"{where}: 'metrics' must be an object of metric id: tolerance")
    metrics = {k: _tolerance(v, f"{where}: metrics.{k}") for k, v in overrides.items()}
    return Tolerances({**DEFAULT_TOLERANCES, **kinds}, metrics)


TOLERANCES_ABOUT = (
    "Per kind of metric: a number passes when |got - golden| <= atol + rtol * |golden| "
    "(numpy's isclose), in the metric's unit. Edit a kind here, or add an entry under "
    "'metrics' by a metric's id (as pbdlab regress check prints it) to override one metric. "
    "Strings, booleans, row labels, raw and model hashes and the re-recorded messages are "
    "always compared exactly.")


def tolerances_json(kinds: Mapping[str, Tolerance] = DEFAULT_TOLERANCES,
                    metrics: Mapping[str, Tolerance] | None = None) -> dict[str, Any]:
    def one(t: Tolerance) -> dict[str, Any]:
        return {"atol": t.atol, "rtol": t.rtol, "why": t.why}

    return {"_about": TOLERANCES_ABOUT, "kinds": {k: one(t) for k, t in kinds.items()},
            "metrics": {k: one(t) for k, t in (metrics or {}).items()}}


def _emit(obj: Any, indent: str = "") -> str:
    """JSON with every list of scalars on one line (a table row, a label list)."""
    inner = indent + "  "
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_emit(v, inner)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + f"\n{indent}}}"
    if isinstance(obj, list):
        if all(not isinstance(v, dict | list) for v in obj):
            return json.dumps(obj, allow_nan=False)
        return "[\n" + ",\n".join(f"{inner}{_emit(v, inner)}" for v in obj) + f"\n{indent}]"
    return json.dumps(obj, allow_nan=False)


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".part")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        raise GoldenError(f"cannot write {path}: {exc.strerror or exc}") from exc


def write_golden(folder: Path, doc: Mapping[str, Any], metrics: Sequence[Metric]) -> Path:
    """Write golden.json: ``doc`` (raw, models, inputs, created) and the metrics."""
    body = {"format": FORMAT, "version": VERSION, **doc,
            "metrics": [m.to_json() for m in metrics]}
    path = Path(folder) / GOLDEN
    _write_text(path, _emit(body) + "\n")
    return path


def write_tolerances(folder: Path, tolerances: Mapping[str, Any]) -> Path:
    path = Path(folder) / TOLERANCES
    _write_text(path, json.dumps(tolerances, indent=2, ensure_ascii=False) + "\n")
    return path
