"""Golden-run regression: record what the pipeline makes of some raw files, check it again.

:func:`record_golden` replays each raw file through zenoh into the recorder
(:func:`services.app.replay.rerecord`, the real path), and keeps what came out: the raw
files' sha256, the re-recorded messages per channel, and by kind of file

- a bottle trial (``pbd/<rig>/{ft,mocap,tactile,kinect}``): the alignment's clock offsets,
  drifts and cycles (``pbdlab align``), the cycles {s, τ, F} that training reads, and with a
  bottle model the module each cycle belongs to (:func:`cycle_modules`);
- a robot run (``pbdlab run bottle --out``): with a bottle model, the controller's commands
  and responsibilities on every replayed tick (:func:`services.controller.replay.replay_run`);
- a box trial (the Kinect only): with a boxes model, its recognition (§5.2.2);

and for the models themselves: grasp plans from a fixed, seeded set of starting poses, and
boxes motions for fixed mixtures (both stored in the golden as inputs). :func:`check_golden`
does it all again and compares metric by metric (:mod:`services.app.golden`).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from recorder.alignment import AlignParams
from services.app.golden import (
    GOLDEN,
    TOLERANCES,
    Golden,
    GoldenError,
    Metric,
    MetricResult,
    Tolerance,
    compare,
    failed,
    junit_xml,
    read_golden,
    read_tolerances,
    skipped,
    tolerances_json,
    write_golden,
    write_tolerances,
)
from services.app.progress import Progress, silent
from services.app.regress_pipeline import (
    KINDS,
    Raw,
    cycle_modules,
    default_mixtures,
    grasp_poses,
    kind_of,
    recording_metric,
    run_pipeline,
)

__all__ = ["CheckRequest", "CheckResult", "RecordRequest", "RecordResult", "check_golden",
           "cycle_modules", "record_golden"]  # cycle_modules: re-exported, the docs name it

SETTING_KINDS = ("align.params", "model.sha256")
RESERVED = ("align", *KINDS)  # metric id prefixes that are not raw files


@dataclass(frozen=True)
class RecordRequest:
    """Record a golden folder ``golden`` from ``raw`` files and at most one model per kind.

    ``grasp_poses`` starting hand poses are drawn with ``seed`` (3–20 cm from the object's
    centre, uniformly random orientation); ``mixtures`` are the boxes mixtures to generate
    (None: every primitive alone, and the first two and last two half and half).
    ``work``: keep the re-recorded and aligned files there (default: a temporary folder).
    """

    golden: Path
    raw: tuple[Path, ...]
    models: tuple[Path, ...] = ()
    params: AlignParams = AlignParams()
    grasp_poses: int = 8
    seed: int = 0
    mixtures: tuple[Mapping[str, float], ...] | None = None
    work: Path | None = None


@dataclass(frozen=True)
class CheckRequest:
    """Check ``golden`` again. ``models`` replace the golden's model of the same kind;
    ``params`` are the alignment's (None: the defaults ``pbdlab align`` uses)."""

    golden: Path
    models: tuple[Path, ...] = ()
    params: AlignParams | None = None
    work: Path | None = None


@dataclass(frozen=True)
class RecordResult:
    golden: Path
    metrics: list[Metric]
    tolerances_kept: bool

    def lines(self) -> list[str]:
        out = [f"recorded {m.id}: {m.n_values} values" for m in self.metrics]
        tol = "kept the existing" if self.tolerances_kept else "wrote the default"
        out.append(f"golden: {self.golden / GOLDEN} ({len(self.metrics)} metrics); {tol} "
                   f"{self.golden / TOLERANCES}")
        return out


@dataclass(frozen=True)
class CheckResult:
    """Every metric's comparison, in pipeline order; ``notes`` say what was replaced."""

    golden: Path
    results: list[MetricResult]
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.results)

    @property
    def first_failure(self) -> MetricResult | None:
        """The first failed metric in pipeline order, preferring what the pipeline made
        (a raw file, a recording, a value) over the settings and model hashes that may
        explain it (those fail on their own lines)."""
        bad = [r for r in self.results if not r.passed]
        data = [r for r in bad if r.kind not in SETTING_KINDS]
        return (data or bad)[0] if bad else None

    def first_divergence(self) -> str | None:
        r = self.first_failure
        if r is None:
            return None
        where = f"{r.source}, " if r.source else ""
        return f"{where}{r.id}: {r.divergence()}"

    def lines(self) -> list[str]:
        out = [f"note: {n}" for n in self.notes] + [r.line() for r in self.results]
        n_fail = sum(r.status == "fail" for r in self.results)
        n_skip = sum(r.status == "skip" for r in self.results)
        first = self.first_divergence()
        if first is not None:
            out.append(f"first divergence: {first}")
        verdict = "REGRESSION" if n_fail else "pass"
        out.append(f"{verdict}: {len(self.results) - n_fail - n_skip} passed, {n_fail} failed, "
                   f"{n_skip} skipped of {len(self.results)} metrics against "
                   f"{self.golden / GOLDEN} in {self.seconds:.1f} s")
        return out

    def to_json(self) -> dict[str, Any]:
        return {"golden": str(self.golden), "passed": self.passed,
                "first_divergence": self.first_divergence(), "notes": self.notes,
                "seconds": self.seconds, "metrics": [r.to_json() for r in self.results]}

    def junit_xml(self) -> bytes:
        return junit_xml(self.results, self.golden.resolve().name or "golden", self.seconds)


@contextmanager
def _workdir(work: Path | None) -> Iterator[Path]:
    if work is not None:
        work.mkdir(parents=True, exist_ok=True)
        yield work
        return
    with tempfile.TemporaryDirectory(prefix="pbdlab-regress-") as tmp:
        yield Path(tmp)


def _models_by_kind(paths: Sequence[Path]) -> dict[str, Path]:
    from services.app.store import read_kind

    out: dict[str, Path] = {}
    for p in paths:
        kind = read_kind(Path(p))
        if kind in out:
            raise GoldenError(f"models: two {kind} models ({out[kind]}, {p}); a golden holds "
                              f"at most one model of each kind")
        out[kind] = Path(p)
    return out


def _arrays_sha(folder: Path) -> str:
    from services.app.store import read_manifest

    return str(read_manifest(folder).get("files", {}).get("arrays.npz", ""))


def _rel(path: Path, folder: Path) -> str:
    import os

    return os.path.relpath(Path(path).resolve(), Path(folder).resolve())


# --------------------------------------------------------------------------- use cases


def record_golden(req: RecordRequest, progress: Progress = silent) -> RecordResult:
    """Run the pipeline on ``req.raw`` (and models) and write ``golden.json``; write the
    default ``tolerances.json`` unless the folder has one (an edited one is kept)."""
    from services.trainer.artifact import file_sha256

    if not req.raw:
        raise GoldenError("raw: give at least one raw recording")
    if not (isinstance(req.grasp_poses, int) and 1 <= req.grasp_poses <= 1000):
        raise GoldenError(f"grasp_poses must be in [1, 1000], got {req.grasp_poses!r}")
    from services.app.align import session_name

    models = _models_by_kind(req.models)
    raws: list[Raw] = []
    for p in req.raw:
        p = Path(p)
        if not p.is_file():
            raise GoldenError(f"{p}: no such raw recording")
        name = session_name(p)
        if any(r.name == name for r in raws) or name in RESERVED:
            raise GoldenError(f"raw: {p.name} would be named {name}, which "
                              f"{'another file has' if name not in RESERVED else 'a model uses'}"
                              f"; rename it")
        raws.append(Raw(name, p, kind_of(p)))
    try:
        req.golden.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise GoldenError(f"cannot create {req.golden}: {exc.strerror or exc}") from exc
    inputs: dict[str, Any] = {}
    if "grasp" in models:
        inputs["grasp_poses"] = grasp_poses(req.grasp_poses, req.seed)
    if "boxes" in models:
        from services.app.store import ModelStore

        prims = ModelStore().load(models["boxes"], "boxes").primitives
        mixes = req.mixtures if req.mixtures is not None else default_mixtures(prims)
        inputs["boxes_mixtures"] = [dict(m) for m in mixes]
        inputs["boxes_seed"] = req.seed
    with _workdir(req.work) as work:
        out = run_pipeline(raws, models, inputs, req.params, work, progress)
    if out.errors:
        prefix, msg = next(iter(out.errors.items()))
        raise GoldenError(f"{prefix.rstrip('/')}: {msg}; nothing recorded")
    for m in out.metrics.values():
        if m.kind == "recording.messages" and any(r[1] for r in m.values):
            bad = next(f"{row}: {r[1]}" for row, r in zip(m.rows or (), m.values, strict=True)
                       if r[1])
            raise GoldenError(f"{m.source}: the round trip through zenoh changed it ({bad}); "
                              f"nothing recorded")
    metrics = list(out.metrics.values())
    golden_metrics = []
    for m in metrics:  # the golden keeps the original's counts and no difference
        if m.kind == "recording.messages":
            raw = next(r for r in raws if r.name == m.id.split("/")[0])
            m = recording_metric(raw.name, raw.path, None)
        golden_metrics.append(m)
    doc = {
        "created": {"unix_s": round(time.time(), 3), "pbdlab": _version(),
                    "align_params": {f.name: _jsonable(getattr(req.params, f.name))
                                     for f in fields(req.params)}},
        "raw": [{"name": r.name, "path": _rel(r.path, req.golden), "kind": r.kind,
                 "sha256": file_sha256(r.path)} for r in raws],
        "models": [{"kind": k, "path": _rel(p, req.golden), "arrays_sha256": _arrays_sha(p)}
                   for k, p in models.items()],
        "inputs": inputs,
    }
    write_golden(req.golden, doc, golden_metrics)
    kept = (req.golden / TOLERANCES).exists()
    if not kept:
        write_tolerances(req.golden, tolerances_json())
    progress(f"wrote {req.golden / GOLDEN}")
    return RecordResult(req.golden, golden_metrics, kept)


def _jsonable(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pbdlab")
    except PackageNotFoundError:
        return "unknown"


def _check_models(golden: Golden, given: Sequence[Path]) -> tuple[dict[str, Path], list[str]]:
    """The model per kind to run: the golden's, or one given in its place."""
    have = {str(m["kind"]): golden.path(m) for m in golden.models}
    notes = []
    for kind, path in _models_by_kind(given).items():
        if kind not in have:
            held = ", ".join(have) or "no"
            raise GoldenError(f"{path}: a {kind} model, but the golden holds {held} models "
                              f"(record one with a {kind} model to check it)")
        have[kind] = path
        notes.append(f"the golden's {kind} model replaced by {path}")
    return have, notes


def _same_hash(golden: Metric, sha256: str) -> MetricResult:
    return compare(golden, Metric.table(golden.id, golden.kind, golden.columns, [[sha256]]),
                   Tolerance(0.0, 0.0))


def _hashes(golden: Golden) -> tuple[list[Raw], list[MetricResult]]:
    """The golden's raw files, and whether each still has its sha256 (checked first: a
    changed raw file is its own failure, and its metrics are not run)."""
    from services.trainer.artifact import file_sha256

    raws, results = [], []
    for e in golden.raw:
        path = golden.path(e)
        if not path.is_file():
            raise GoldenError(f"{golden.folder / GOLDEN}: raw file {e['path']} ({path}) is "
                              f"missing")
        m = Metric.table(f"{e['name']}/raw/sha256", "raw.sha256", ["sha256"], [[e["sha256"]]],
                         source=path.name)
        results.append(_same_hash(m, file_sha256(path)))
        raws.append(Raw(str(e["name"]), path, str(e["kind"])))
    return raws, results


def check_golden(req: CheckRequest, progress: Progress = silent) -> CheckResult:
    """Replay, align and run the models again; compare every metric with the golden.

    Raises :class:`GoldenError` (bad input) for a missing or malformed golden folder, a
    missing raw file or model, or a model of a kind the golden does not hold; a changed raw
    file, model or value is a failed metric in the result.
    """
    t0 = time.perf_counter()
    golden = read_golden(req.golden)
    tol = read_tolerances(req.golden)
    models, notes = _check_models(golden, req.models)
    raws, results = _hashes(golden)
    changed = {r.source for r in results if r.status == "fail"}
    given = set(_models_by_kind(req.models))
    for e in golden.models:
        kind = str(e["kind"])
        m = Metric.table(f"{kind}/model/sha256", "model.sha256", ["arrays_sha256"],
                         [[e["arrays_sha256"]]])
        if kind in given:
            results.append(skipped(m, f"the {kind} model given in its place is checked by "
                                      f"its outputs"))
        else:
            results.append(_same_hash(m, _arrays_sha(models[kind])))
    with _workdir(req.work) as work:
        out = run_pipeline([r for r in raws if r.path.name not in changed], models,
                           golden.inputs, req.params or AlignParams(), work, progress)
    for g in golden.metrics:
        t = tol.of(g.id, g.kind)
        if g.source is not None and g.source in changed:
            results.append(skipped(g, "not run: the raw file changed", t))
        elif g.id in out.metrics:
            results.append(compare(g, out.metrics[g.id], t))
        else:
            results.append(failed(g, out.why_missing(g.id), t))
    extra = sorted(set(out.metrics) - {g.id for g in golden.metrics})
    if extra:
        notes.append(f"not in the golden (not compared): {', '.join(extra)}")
    return CheckResult(req.golden, results, notes, time.perf_counter() - t0)
