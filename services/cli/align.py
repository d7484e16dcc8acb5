"""``pbdlab align``: a raw recording, or a dataset folder, on one 100 Hz clock by its taps."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import add_jobs, number
from services.cli.output import bar, out


def register(sub: Any) -> None:
    p = sub.add_parser(
        "align", help="put a raw recording (or a dataset folder) on one 100 Hz clock by its taps",
        description="Find the three synchronisation taps in every channel, put every channel "
                    "on one clock (t = 0 at the last tap), resample to 100 Hz, low-pass, "
                    "derive cap angle, torque, grip force and hand position, and cut the "
                    "turning cycles by contact (labels <setup>_<cycle>).")
    p.add_argument("source", type=Path, help="raw MCAP recording, or a folder of *.raw.mcap")
    p.add_argument("--out", type=Path, required=True,
                   help="aligned MCAP file to write (a folder when SOURCE is a folder)")
    p.add_argument("--report", type=Path, default=None,
                   help="also write the alignment report as JSON (file mode; in folder mode "
                        "every file gets <session>.alignment.json)")
    p.add_argument("--cutoff-hz", type=number(0, 49.9, lo_open=True), default=10.0,
                   help="low-pass cut-off after resampling, Hz, below the 50 Hz Nyquist "
                        "frequency (default 10)")
    p.add_argument("--filter-order", type=number(1, 8, integer=True), default=2,
                   help="Butterworth order, applied forward and backward (default 2)")
    p.add_argument("--max-gap-samples", type=number(0, lo_open=True), default=4.0,
                   help="a source gap longer than this many sample periods stays a gap "
                        "(default 4)")
    p.add_argument("--no-skeleton-refine", action="store_true",
                   help="time the Kinect by its taps only, not by its hand path")
    add_jobs(p, "worker processes in folder mode")
    p.set_defaults(handler=align)


def summary(report: dict[str, Any]) -> list[str]:
    """Per-channel clocks and the cycles of an alignment report, one line each."""
    lines = []
    for name, c in report["channels"].items():
        if name == report["reference"]:
            lines.append(f"  clock {name:8s} reference: t = 0 at its last tap pulse")
            continue
        drift = f", drift {c['drift_ppm']:+.1f} ppm" if c["drift_ppm"] is not None else ""
        lines.append(f"  clock {name:8s} offset {c['offset_s']:+.6f} s vs {report['reference']}"
                     f"{drift}, tap fit residual {c['residual_s'] * 1e3:.2f} ms ({c['method']})")
    for seg in report["segments"]:
        lines.append(f"  cycle {seg['label']} (phase {seg['phase']}): "
                     f"{seg['start_s']:.2f}-{seg['end_s']:.2f} s after the last tap")
    return lines


def align(args: argparse.Namespace) -> int:
    from learning.errors import ParameterError
    from recorder.alignment import AlignParams
    from services.app.align import align_dataset, align_file

    try:
        params = AlignParams(cutoff_hz=args.cutoff_hz, filter_order=args.filter_order,
                             max_gap_samples=args.max_gap_samples,
                             refine_skeleton=not args.no_skeleton_refine)
    except ValueError as exc:
        raise ParameterError(str(exc)) from None
    if args.source.is_dir():
        with bar("aligning", "file", lines=True) as progress:
            dataset = align_dataset(args.source, args.out, params, jobs=args.jobs,
                                    progress=progress)
        out(dataset.lines()[-1])
        return 0 if dataset.ok else 1
    if not args.source.exists():
        raise ParameterError(f"{args.source}: no such file or folder")
    if args.out.is_dir():
        raise ParameterError(f"{args.out} is a folder; give the aligned file to write")
    result = align_file(args.source, args.out, args.report, params)
    if result.error is not None or result.report is None:
        raise ParameterError(str(result.error))
    out(result.line())
    for line in summary(result.report):
        out(line)
    if args.report is not None:
        out(f"report: {args.report}")
    return 0
