"""Collecting the 21-trial bottle dataset as fast as the machine allows, against real time.

Rig and recorder run as separate processes talking over zenoh, one pair per trial, exactly
as ``pbdlab collect bottle`` does; the baseline is the demonstrations' own duration.

    python -m bench.collect_speed [--out DIR] [--speed max] [--trials 3]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from services.app.collect import CollectConfig, collect_dataset
from services.cli.options import speed as _speed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="keep the dataset here")
    ap.add_argument("--speed", type=_speed, default=0.0, help="playback speed (default max)")
    ap.add_argument("--trials", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        result = collect_dataset(CollectConfig(out=out, trials=args.trials, speed=args.speed))
        world = sum(t.world_s for t in result.trials)
        msgs = sum(t.messages for t in result.trials)
        lost = {t.session_id: t.missing for t in result.trials if t.missing}
        print(f"trials: {len(result.trials)}  messages: {msgs:,}  lost: {lost or 'none'}")
        print(f"demonstration time (real-time baseline): {world:.1f} s")
        print(f"wall time: {result.wall_s:.1f} s  ->  {world / result.wall_s:.1f}x real time "
              f"({msgs / result.wall_s:,.0f} msg/s end to end, process start-up included)")


if __name__ == "__main__":
    main()
