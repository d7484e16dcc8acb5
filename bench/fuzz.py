"""The longer fuzzing run (issue 16): the properties of ``tests/test_fuzz_*.py`` with many
more examples, random instead of derandomized, and atheris' coverage-guided targets when
atheris is installed.

Each target gets an equal share of ``--minutes``. A failure (an exception other than a
``PbdlabError``, a hang, a broken property) is kept by its type and place, with the first
example that raised it, and the run goes on; the table at the end gives the examples tried
and the distinct failures per target. Exit status 1 when any target failed.

    python -m bench.fuzz [--minutes 10] [--only NAME ...] [--atheris-share 0.3]
                         [--crashes DIR] [--list]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

# Test modules whose fuzz_targets(folder) name their properties.
MODULES = ("tests.test_fuzz_recordings", "tests.test_fuzz_align", "tests.test_fuzz_models",
           "tests.test_fuzz_api")
ROUND = 25  # examples per hypothesis run; the clock is checked between runs

# (strategy, check): check returns an outcome's name, or (name, calls made) for an example
# that is a whole run of its own (the API's stateful scenarios).
Target = tuple[st.SearchStrategy[Any], Callable[[Any], Any]]


@dataclass
class Tally:
    """What one target's run found."""

    name: str
    tried: int = 0
    seconds: float = 0.0
    outcomes: Counter[str] = field(default_factory=Counter)
    failures: dict[str, str] = field(default_factory=dict)  # "Type at file:line" -> example
    calls: int = 0  # what one example holds, where it holds several (the API's scenarios)


def _where(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in tb if "/site-packages/" not in f.filename] or tb
    frame = (ours[-1] if ours else None)
    place = f"{Path(frame.filename).name}:{frame.lineno}" if frame else "?"
    return f"{type(exc).__name__} at {place}"


def fuzz_target(name: str, target: Target, seconds: float) -> Tally:
    """``target``'s check on random examples for ``seconds``; failures are kept, not raised."""
    strategy, check = target
    tally = Tally(name)
    stop = time.monotonic() + seconds
    t0 = time.perf_counter()

    def body(value: Any) -> None:
        if time.monotonic() > stop:
            return
        tally.tried += 1
        try:
            outcome = check(value)
            if isinstance(outcome, tuple):
                outcome, calls = outcome
                tally.calls += calls
            tally.outcomes[outcome] += 1
        except Exception as exc:  # noqa: BLE001 - every failure is counted and shown
            key = _where(exc)
            tally.outcomes["FAILED"] += 1
            if key not in tally.failures:
                tally.failures[key] = f"{str(exc)[:300]!r} on {repr(value)[:300]}"

    run = given(strategy)(settings(max_examples=ROUND, deadline=None, derandomize=False,
                                   database=None, suppress_health_check=list(HealthCheck),
                                   print_blob=False)(body))
    while time.monotonic() < stop:
        run()
    tally.seconds = time.perf_counter() - t0
    return tally


# --- atheris --------------------------------------------------------------------------------

ATHERIS = ("mcap_scan", "recover", "decode")
ATHERIS_STARTUP_S = 8  # a child's imports and corpus, out of its share of the time


def atheris_available() -> bool:
    try:
        import atheris  # noqa: F401
    except ImportError:
        return False
    return True


def run_atheris(name: str, seconds: float, work: Path, keep: Path) -> Tally:
    """One atheris target in a child process for ``seconds``: libFuzzer's executions and
    any crash it saved (under ``keep``)."""
    tally = Tally(f"atheris.{name}")
    crashes = keep / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"
    crashes.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "bench.fuzz", "--atheris-child", name, "--work", str(work),
         f"-max_total_time={max(1, int(seconds - ATHERIS_STARTUP_S))}", "-print_final_stats=1",
         f"-artifact_prefix={crashes}/", "-max_len=262144", "-rss_limit_mb=4096"],
        capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1],
        timeout=seconds + 300)
    tally.seconds = time.perf_counter() - t0
    for line in proc.stdout.splitlines() + proc.stderr.splitlines():
        if line.startswith("stat::number_of_executed_units:"):
            tally.tried = int(line.split(":")[-1])
    saved = sorted(crashes.iterdir())
    if not saved:
        crashes.rmdir()
    if proc.returncode != 0 or saved:
        tail = [ln for ln in proc.stderr.splitlines() if ln.strip()][-12:]
        tally.failures[f"exit {proc.returncode}"] = " | ".join(tail)[-600:] + (
            f" (saved {saved[0]})" if saved else "")
    tally.outcomes["runs"] = tally.tried
    return tally


def _atheris_child(name: str, work: Path, argv: list[str]) -> None:
    """The process atheris fuzzes in: the target's modules instrumented, a seed corpus of
    the real recordings. A hang is the checks' own (their SIGALRM), reported as a crash."""
    import importlib

    import atheris

    with atheris.instrument_imports():
        import recorder.decode
        import recorder.mcap_scan
        import recorder.pbwire
        import recorder.reading
        import recorder.recover  # noqa: F401
    rec: Any = importlib.import_module(MODULES[0])  # the tests, which mypy does not check

    folder = Path(tempfile.mkdtemp(dir=work))
    sources = rec.make_sources(folder / "corpus")
    seeds = folder / "seeds"
    seeds.mkdir()
    for i, s in enumerate(sources):
        (seeds / f"{i}.mcap").write_bytes(s.data[:262144])
    scratch = folder / "scratch"
    scratch.mkdir()
    real = rec.real_payloads()
    classes = list(rec.DECODED)

    def one(data: bytes) -> None:
        if name == "mcap_scan":
            rec.check_scan(data)
        elif name == "recover":
            rec.check_file(data, scratch)
        else:
            fdp = atheris.FuzzedDataProvider(data)
            cls = classes[fdp.ConsumeIntInRange(0, len(classes) - 1)]
            payloads = [fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 96))
                        for _ in range(fdp.ConsumeIntInRange(1, 12))]
            if fdp.ConsumeBool():
                some = real[cls].payloads
                payloads.append(some[fdp.ConsumeIntInRange(0, len(some) - 1)])
            rec.check_payloads(cls, payloads, real[cls].meta)

    corpus = [str(seeds)] if name != "decode" else []
    atheris.Setup([sys.argv[0], *argv, *corpus], one)
    atheris.Fuzz()


# --- the run --------------------------------------------------------------------------------


def all_targets(work: Path) -> dict[str, Target]:
    import importlib

    found: dict[str, Target] = {}
    for name in MODULES:
        module = importlib.import_module(name)
        folder = work / name.rsplit(".", 1)[-1]
        folder.mkdir(parents=True, exist_ok=True)
        found.update(module.fuzz_targets(folder))
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="the whole run (default 10)")
    ap.add_argument("--only", nargs="*", default=None, help="targets whose name starts so")
    ap.add_argument("--atheris-share", type=float, default=0.3,
                    help="share of the time for atheris' targets, if installed (default 0.3)")
    ap.add_argument("--list", action="store_true", help="list the targets and stop")
    ap.add_argument("--crashes", type=Path,
                    default=Path(tempfile.gettempdir()) / "pbdlab-fuzz-crashes",
                    help="where atheris saves the inputs that crashed (default: "
                         "$TMPDIR/pbdlab-fuzz-crashes)")
    ap.add_argument("--atheris-child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--work", type=Path, default=None, help=argparse.SUPPRESS)
    args, rest = ap.parse_known_args(argv)
    if args.atheris_child:
        _atheris_child(args.atheris_child, args.work, rest)
        return 0
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests package
    with tempfile.TemporaryDirectory(prefix="pbdlab-fuzz-") as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        targets = all_targets(work)
        setup_s = time.perf_counter() - t0
        chosen = {k: v for k, v in targets.items()
                  if args.only is None or any(k.startswith(o) for o in args.only)}
        fuzzers = [a for a in ATHERIS if args.only is None
                   or any(f"atheris.{a}".startswith(o) for o in args.only)]
        if not atheris_available() or args.atheris_share <= 0:
            fuzzers = []
        if args.list:
            print("\n".join([*chosen, *(f"atheris.{a}" for a in fuzzers)]))
            return 0
        budget = max(args.minutes * 60 - setup_s, 1.0)
        share = args.atheris_share if fuzzers and chosen else (1.0 if fuzzers else 0.0)
        per_h = budget * (1 - share) / max(len(chosen), 1)
        per_a = budget * share / max(len(fuzzers), 1)
        print(f"setup {setup_s:.1f} s; {len(chosen)} hypothesis targets × {per_h:.0f} s, "
              f"{len(fuzzers)} atheris targets × {per_a:.0f} s"
              + ("" if atheris_available() else " (atheris is not installed)"), flush=True)
        tallies = []
        for name, target in chosen.items():
            tallies.append(fuzz_target(name, target, per_h))
            _print(tallies[-1])
        for name in fuzzers:
            tallies.append(run_atheris(name, per_a, work, args.crashes))
            _print(tallies[-1])
    print(f"\n{'target':26} {'examples':>9} {'(calls)':>9} {'ex/s':>7} {'failures':>8}")
    for t in tallies:
        rate = t.tried / t.seconds if t.seconds else 0.0
        calls = str(t.calls) if t.calls else ""
        print(f"{t.name:26} {t.tried:9d} {calls:>9} {rate:7.1f} {len(t.failures):8d}")
    print(f"{'total':26} {sum(t.tried for t in tallies):9d} {'':9} {'':7} "
          f"{sum(len(t.failures) for t in tallies):8d}")
    return 1 if any(t.failures for t in tallies) else 0


def _print(t: Tally) -> None:
    outcomes = ", ".join(f"{k} {v}" for k, v in t.outcomes.most_common())
    calls = f", {t.calls} calls" if t.calls else ""
    print(f"{t.name}: {t.tried} examples{calls} in {t.seconds:.0f} s ({outcomes})", flush=True)
    for key, ex in t.failures.items():
        print(f"  FAIL {key}: {ex}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
