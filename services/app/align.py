"""Aligning files: one raw recording, or a whole collected dataset with an index.

The edge around :func:`recorder.align.align`: reading, writing, the JSON report, the dataset
index, worker processes and progress. A dataset folder's raw files (``*.raw.mcap``) each
give ``<session>.aligned.mcap`` and ``<session>.alignment.json``; ``index.json`` lists every
segment with its setup, trial, cycle, phase, start and end, and every file that failed.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from learning.errors import PbdlabError
from recorder.align import align
from recorder.aligned_io import write_aligned
from recorder.alignment import AlignParams
from recorder.reading import read_recording
from services.app.progress import Progress, silent

INDEX_NAME = "index.json"
RAW_SUFFIX = ".raw.mcap"


@dataclass(frozen=True)
class FileResult:
    """What aligning one file gave: output paths, segments and clocks, or the error."""

    source: Path
    out: Path | None
    report: dict[str, Any] | None
    error: str | None
    duration_s: float = 0.0
    seconds: float = 0.0

    def line(self) -> str:
        if self.error is not None:
            return f"FAILED {self.error}"
        assert self.report is not None
        clocks = self.report["channels"]
        offsets = ", ".join(f"{n} {c['offset_s']:+.4f} s (±{_rms_ms(c):.2f} ms)"
                            for n, c in clocks.items() if n != self.report["reference"])
        labels = " ".join(s["label"] for s in self.report["segments"])
        return (f"{self.source.name} -> {self.out}: {len(self.report['segments'])} cycles "
                f"[{labels}]; clocks vs {self.report['reference']}: {offsets}")


def _rms_ms(c: dict[str, Any]) -> float:
    return float(c["residual_s"]) * 1e3


def session_name(path: Path) -> str:
    """``b3c2_t1`` for ``b3c2_t1.raw.mcap`` (or ``b3c2_t1.mcap``)."""
    name = path.name
    for suffix in (RAW_SUFFIX, ".mcap"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def align_file(source: Path, out: Path, report: Path | None = None,
               params: AlignParams | None = None) -> FileResult:
    """Read, align and write one file; PbdlabErrors become the result's ``error``."""
    t0 = time.perf_counter()
    try:
        rec = read_recording(source)
        aligned = align(rec, params)
        write_aligned(out, aligned, rig=rec.rig, source_metadata=rec.metadata)
    except PbdlabError as exc:
        return FileResult(source, None, None, str(exc))
    data = aligned.report()
    data["truncated_source"] = rec.truncated
    if report is not None:
        _write_json(report, data)
    return FileResult(source, out, data, None, aligned.duration_s, time.perf_counter() - t0)


def _write_json(path: Path, data: object) -> None:
    tmp = path.with_name(path.name + ".part")
    try:
        tmp.write_text(json.dumps(data, indent=2) + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        raise PbdlabError(f"cannot write {path}: {exc.strerror or exc}") from exc


@dataclass
class DatasetResult:
    """Every file of a dataset folder, and the index written."""

    index: Path
    files: list[FileResult] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(f.error is None for f in self.files)

    def lines(self) -> list[str]:
        lines = [f.line() for f in self.files]
        done = [f for f in self.files if f.error is None]
        n_seg = sum(len(f.report["segments"]) for f in done if f.report)
        recorded = sum(f.duration_s for f in done)
        spent = sum(f.seconds for f in done)
        speed = f", {recorded / spent:.0f}× real time per worker" if spent > 0 else ""
        lines.append(f"aligned {len(done)}/{len(self.files)} files, {n_seg} cycles, "
                     f"{recorded:.1f} s of recording{speed}; index: {self.index}")
        return lines


def raw_files(folder: Path) -> list[Path]:
    """The raw recordings of a dataset folder, by name."""
    files = sorted(folder.glob(f"*{RAW_SUFFIX}"))
    if not files:
        files = sorted(p for p in folder.glob("*.mcap") if not p.name.endswith(".aligned.mcap"))
    if not files:
        raise PbdlabError(f"{folder}: no raw recordings (*{RAW_SUFFIX}) to align")
    return files


def _job(args: tuple[Path, Path, Path, AlignParams]) -> FileResult:
    return align_file(*args)


def align_dataset(folder: Path, out: Path, params: AlignParams | None = None, *,
                  jobs: int = 1, progress: Progress = silent) -> DatasetResult:
    """Align every raw file of ``folder`` into ``out`` and write ``out/index.json``;
    ``progress`` gets each file's result line as it is done."""
    files = raw_files(folder)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PbdlabError(f"cannot create {out}: {exc.strerror or exc}") from exc
    params = params or AlignParams()
    work = [(f, out / f"{session_name(f)}.aligned.mcap", out / f"{session_name(f)}.alignment.json",
             params) for f in files]
    result = DatasetResult(out / INDEX_NAME)

    def collect(it: Iterator[FileResult]) -> list[FileResult]:
        done = []
        for r in it:
            done.append(r)
            progress(r.line(), len(done), len(work))
        return done

    if jobs > 1 and len(work) > 1:
        with ProcessPoolExecutor(max_workers=min(jobs, len(work))) as pool:
            result.files = collect(pool.map(_job, work))
    else:
        result.files = collect(align_file(*w) for w in work)
    _write_json(result.index, _index(folder, result))
    return result


def _index(folder: Path, result: DatasetResult) -> dict[str, Any]:
    segments, files, failed = [], [], []
    for f in result.files:
        if f.error is not None or f.report is None or f.out is None:
            failed.append({"source": str(f.source), "error": f.error})
            continue
        name = session_name(f.source)
        files.append({"session_id": name, "source": str(f.source), "aligned": f.out.name,
                      "report": f"{name}.alignment.json", "reference": f.report["reference"],
                      "cycles": len(f.report["segments"])})
        for s in f.report["segments"]:
            segments.append({**s, "session_id": name, "file": f.out.name})
    return {"source": str(folder), "rate_hz": 100, "files": files, "segments": segments,
            "failed": failed}


def _simulated_job(args: tuple[str, int, int, Path]) -> Path:
    from services.sim.recording import simulated_recording

    setup, trial, seed, out = args
    rec = simulated_recording(setup, trial, seed)
    path = out / f"{setup}_t{trial}.aligned.mcap"
    write_aligned(path, align(rec), rig=rec.rig, source_metadata=rec.metadata)
    return path


def simulate_aligned_dataset(out: Path, setups: tuple[str, ...], trials: int, seed: int = 0, *,
                             jobs: int = 1) -> list[Path]:
    """Aligned files of simulated trials without the rig and Zenoh (for benches and quick
    datasets): the simulator's sampled arrays, as a raw file of the same trial reads, go
    through the same aligner and writer as ``pbdlab align``."""
    out.mkdir(parents=True, exist_ok=True)
    work = [(s, t, seed, out) for s in setups for t in range(1, trials + 1)]
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            return list(pool.map(_simulated_job, work))
    return [_simulated_job(w) for w in work]
