"""Tap alignment against the simulator's true clocks, beside plain cross-correlation, in one run.

Accuracy: for the 21-trial dataset (7 training setups × trials 1–3, seed 0, the devices' own
clocks) and a sweep of random trials with random clocks (offset ±0.3–10 s, drift ±0–100 ppm,
stamp jitter 0.5–3 × nominal), each channel's recovered offset, the common clock's zero (the
true last start tap must land on t = 0) and the drift are compared with the ground truth.
Baseline: the offset a person gets by cross-correlating tap envelopes (1 kHz grid, signal minus
a 0.5 s moving median, first 10 s, FFT correlation, parabolic peak). Speed: ``align()`` alone,
and ``read_recording`` + ``align`` per raw file with ``--dataset``, as × real time.

    python -m bench.align_accuracy [--trials-sweep 60] [--dataset DIR] [--json OUT] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.ndimage import median_filter
from scipy.signal import correlate, correlation_lags
from tqdm import tqdm

from recorder.align import align
from recorder.alignment import Aligned
from recorder.arrays import RecordingArrays
from recorder.reading import read_recording
from recorder.tap_search import CHANNELS
from recorder.tap_search import tap_signals as aligner_tap_signals
from services.sim.bottle.demonstration import TRAINING_SETUPS
from services.sim.devices import DEVICE_SPECS, DeviceClock, DeviceSpec
from services.sim.recording import simulated_recording

MEDIAN_TARGET_MS = 0.5
MAX_TARGET_MS = 2.0
SPEED_TARGET_X = 300.0
SWEEP_SEED = 20250613


# --- ground truth -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Truth:
    """True device clocks (s, ppm), true start tap times (s, world) and the stamp anchor (ns)."""

    clocks: dict[str, DeviceClock]
    tap_times_s: np.ndarray
    anchor_ns: int

    def reading_s(self, channel: str) -> float:
        """Jitter-free reading of ``channel``'s clock at the last start tap, s."""
        return float(self.clocks[channel].reading_s(self.tap_times_s[2]))

    def offset_s(self, channel: str, ref: str) -> float:
        """True offset: this clock's reading minus the reference's at the last start tap, s."""
        return self.reading_s(channel) - self.reading_s(ref)

    def stamp_ns(self, channel: str) -> int:
        """The stamp ``channel`` would put on the last start tap, int ns."""
        return self.anchor_ns + int(round(self.reading_s(channel) * 1e9))

    def drift_ppm(self, channel: str, ref: str) -> float:
        """True rate of ``channel`` relative to ``ref``, ppm."""
        d_c, d_r = (self.clocks[n].drift_ppm * 1e-6 for n in (channel, ref))
        return ((1.0 + d_c) / (1.0 + d_r) - 1.0) * 1e6


def truth_of(rec: RecordingArrays) -> Truth:
    """The ``sim_ground_truth`` metadata record (JSON strings) of a simulated or raw recording."""
    md = rec.metadata["sim_ground_truth"]
    devices = json.loads(md["devices"])
    clocks = {d: DeviceClock(float(v["offset_s"]), float(v["drift_ppm"]), float(v["jitter_s"]))
              for d, v in devices.items()}
    return Truth(clocks, np.asarray(json.loads(md["tap_times_s"]), dtype=np.float64),
                 int(md["anchor_unix_ns"]))


# --- baseline: cross-correlation of tap envelopes ---------------------------------------------


def tap_signals(rec: RecordingArrays) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per channel the aligner's own 1-D tap signal: (stamps int64 ns, values), finite, sorted."""
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for channel, (stamp_ns, x) in aligner_tap_signals(rec).items():
        ok = np.isfinite(x)
        order = np.argsort(stamp_ns[ok], kind="stable")
        out[channel] = (np.asarray(stamp_ns[ok][order], np.int64),
                        np.asarray(x[ok][order], np.float64))
    return out


def envelope(stamp_ns: np.ndarray, x: np.ndarray, *, rate_hz: float = 1000.0,
             window_s: float = 10.0, median_s: float = 0.5) -> tuple[int, np.ndarray]:
    """Tap envelope on a uniform grid from the first sample: (origin stamp ns, (m,) z-scored).

    The signal minus its moving median (slow content out), clipped at 0, over ``window_s``.
    """
    origin = int(stamp_ns[0])
    t = (stamp_ns - origin).astype(np.float64) * 1e-9
    grid = np.arange(int(min(window_s, t[-1]) * rate_hz)) / rate_hz
    xg = np.interp(grid, t, x)
    size = int(median_s * rate_hz) | 1
    env = np.clip(xg - median_filter(xg, size=size, mode="nearest"), 0.0, None)
    std = float(env.std())
    return origin, (env - env.mean()) / (std if std > 0 else 1.0)


def xcorr_offset_s(sig: tuple[int, np.ndarray], ref: tuple[int, np.ndarray],
                   rate_hz: float = 1000.0) -> float:
    """Clock offset (s) of ``sig`` minus ``ref`` from the peak of their envelopes' correlation."""
    (o_c, e_c), (o_r, e_r) = sig, ref
    c = correlate(e_c, e_r, mode="full", method="fft")
    lags = correlation_lags(len(e_c), len(e_r), mode="full")
    k = int(np.argmax(c))
    frac = 0.0
    if 0 < k < len(c) - 1:  # parabola through the peak and its neighbours
        y0, y1, y2 = c[k - 1 : k + 2]
        den = y0 - 2.0 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    # e_c[i + lag] ≈ e_r[i]: device reading o_c + (i + lag)·dt is the reference's o_r + i·dt.
    return (o_c - o_r) * 1e-9 + (lags[k] + frac) / rate_hz


def baseline_offsets(rec: RecordingArrays, ref: str) -> dict[str, float]:
    sigs = tap_signals(rec)
    envs = {n: envelope(*s) for n, s in sigs.items() if len(s[0]) >= 16}
    if ref not in envs:
        return {}
    return {n: xcorr_offset_s(e, envs[ref]) for n, e in envs.items() if n != ref}


# --- one trial --------------------------------------------------------------------------------


@dataclass
class TrialResult:
    """Errors of one trial: offset and zero errors in s, drift errors in ppm, times in s."""

    name: str
    duration_s: float
    error: str | None = None
    reference: str | None = None
    align_s: float | None = None
    read_s: float | None = None
    offset_err_s: dict[str, float] = field(default_factory=dict)
    zero_err_s: dict[str, float] = field(default_factory=dict)
    drift_err_ppm: dict[str, float] = field(default_factory=dict)
    baseline_err_s: dict[str, float] = field(default_factory=dict)
    sigma_s: dict[str, float] = field(default_factory=dict)
    labels_ok: bool | None = None
    cut_err_s: list[tuple[float, float]] = field(default_factory=list)  # (start, end) per cycle
    methods: dict[str, str] = field(default_factory=dict)
    clocks: dict[str, dict[str, Any]] = field(default_factory=dict)


def _duration_s(rec: RecordingArrays) -> float:
    """Span of the ft stamps, s (the recording's length)."""
    if rec.wrench is None or len(rec.wrench.stamp_ns) < 2:
        return 0.0
    s = rec.wrench.stamp_ns
    return float(int(s.max()) - int(s.min())) * 1e-9


def _score(res: TrialResult, aligned: Aligned, truth: Truth,
           cycles: list[dict[str, Any]]) -> None:
    ref = aligned.reference
    res.reference = ref
    # Cycles: labels, and where each was cut against the simulated contact (common clock).
    t3 = float(truth.tap_times_s[2])
    res.labels_ok = [s.label for s in aligned.segments] == [c["label"] for c in cycles]
    res.cut_err_s = [(s.start_s - (c["contact_start_s"] - t3), s.end_s - (c["contact_end_s"] - t3))
                     for s, c in zip(aligned.segments, cycles, strict=False)]
    for name, clock in aligned.clocks.items():
        res.methods[name] = clock.method
        res.sigma_s[name] = clock.offset_sigma_s
        if name != ref:
            res.offset_err_s[name] = clock.offset_s - truth.offset_s(name, ref)
        zero = clock.to_common(np.array([truth.stamp_ns(name)], dtype=np.int64))
        res.zero_err_s[name] = float(zero[0])
        if clock.drift_ppm is not None and name != ref:
            res.drift_err_ppm[name] = clock.drift_ppm - truth.drift_ppm(name, ref)
        res.clocks[name] = {"offset_s": clock.offset_s, "drift_ppm": clock.drift_ppm,
                            "true_offset_s": truth.offset_s(name, ref),
                            "true_drift_ppm": truth.drift_ppm(name, ref),
                            "tap_offset_s": clock.tap_offset_s}


def evaluate(name: str, rec: RecordingArrays, read_s: float | None = None,
             repeats: int = 1) -> TrialResult:
    """Align ``rec``, score it against its ground truth and run the baseline beside it.

    ``align_s`` is the best of ``repeats`` calls (other work on a shared machine only slows).
    """
    truth = truth_of(rec)
    res = TrialResult(name=name, duration_s=_duration_s(rec), read_s=read_s)
    t0 = time.perf_counter()
    try:
        aligned: Aligned | None = align(rec)
    except Exception as exc:  # a failure is a finding to report, not a reason to stop the run
        res.error = f"{type(exc).__name__}: {exc}"
        aligned = None
    res.align_s = time.perf_counter() - t0
    for _ in range(repeats - 1 if aligned is not None else 0):
        t0 = time.perf_counter()
        align(rec)
        res.align_s = min(res.align_s, time.perf_counter() - t0)
    if aligned is not None:
        _score(res, aligned, truth, json.loads(rec.metadata["sim_ground_truth"]["cycles"]))
    ref = res.reference or "ft"
    for ch, off in baseline_offsets(rec, ref).items():
        res.baseline_err_s[ch] = off - truth.offset_s(ch, ref)
    return res


# --- trial sets -------------------------------------------------------------------------------


def dataset_trials() -> list[tuple[str, str, int, int]]:
    """(name, setup, trial, seed) of the 21-trial dataset."""
    return [(f"{s}_t{k}", s, k, 0) for s in TRAINING_SETUPS for k in (1, 2, 3)]


def sweep_params(n: int, seed: int = SWEEP_SEED) -> list[dict[str, Any]]:
    """``n`` random trials: setup, trial, seed and a random clock per device."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        clocks = {}
        for d, spec in DEVICE_SPECS.items():
            offset = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 10.0))
            clocks[d] = DeviceClock(offset, float(rng.uniform(-100.0, 100.0)),
                                    spec.stamp_jitter_s * float(rng.uniform(0.5, 3.0)))
        out.append({"setup": str(rng.choice(TRAINING_SETUPS)), "trial": int(rng.integers(1, 11)),
                    "seed": int(rng.integers(0, 10_000)), "clocks": clocks})
    return out


def run_simulated(trials: list[tuple[str, str, int, int]], desc: str,
                  clocks: list[dict[str, DeviceClock]] | None = None,
                  repeats: int = 1, specs: dict[str, DeviceSpec] | None = None
                  ) -> list[TrialResult]:
    results = []
    for i, (name, setup, trial, seed) in enumerate(tqdm(trials, desc=desc, leave=False)):
        rec = simulated_recording(setup, trial, seed, clocks=clocks[i] if clocks else None,
                                  specs=specs)
        results.append(evaluate(name, rec, repeats=repeats))
    return results


def run_files(directory: Path, repeats: int = 1) -> list[TrialResult]:
    paths = sorted(directory.glob("*.raw.mcap"))
    if not paths:
        raise SystemExit(f"{directory}: no *.raw.mcap files")
    results = []
    for path in tqdm(paths, desc="raw files", leave=False):
        t0 = time.perf_counter()
        rec = read_recording(path)
        results.append(evaluate(path.name.removesuffix(".raw.mcap"), rec,
                                read_s=time.perf_counter() - t0, repeats=repeats))
    return results


# --- summaries --------------------------------------------------------------------------------


def _stats_ms(values: list[float]) -> dict[str, Any]:
    if not values:
        return {"n": 0, "median_ms": None, "max_ms": None, "pass": None}
    a = np.abs(np.asarray(values)) * 1e3
    med, mx = float(np.median(a)), float(a.max())
    return {"n": len(a), "median_ms": med, "max_ms": mx,
            "pass": med <= MEDIAN_TARGET_MS and mx <= MAX_TARGET_MS}


def summarise(results: list[TrialResult]) -> dict[str, Any]:
    per: dict[str, Any] = {}
    for ch in CHANNELS:
        drift = [abs(r.drift_err_ppm[ch]) for r in results if ch in r.drift_err_ppm]
        per[ch] = {
            "offset": _stats_ms([r.offset_err_s[ch] for r in results if ch in r.offset_err_s]),
            "zero": _stats_ms([r.zero_err_s[ch] for r in results if ch in r.zero_err_s]),
            "baseline_offset": _stats_ms([r.baseline_err_s[ch] for r in results
                                          if ch in r.baseline_err_s]),
            "drift_ppm": {"n": len(drift),
                          "median": float(np.median(drift)) if drift else None,
                          "max": float(np.max(drift)) if drift else None},
            "reference_in": sum(r.reference == ch for r in results),
            "fit_sigma_ms_median": float(np.median(sig)) * 1e3 if (
                sig := [r.sigma_s[ch] for r in results if ch in r.sigma_s]) else None,
        }
    ok = [r for r in results if r.error is None]
    cuts = np.array([e for r in ok for e in r.cut_err_s]).reshape(-1, 2) * 1e3
    taps_only = [r.clocks["kinect"]["tap_offset_s"] - r.clocks["kinect"]["true_offset_s"]
                 for r in ok if "kinect" in r.clocks
                 and r.clocks["kinect"]["tap_offset_s"] is not None]
    per["kinect_taps_only"] = _stats_ms(taps_only)
    per["cycles"] = {
        "trials_with_truth_labels": sum(bool(r.labels_ok) for r in ok),
        "cycles": len(cuts),
        "start_err_ms_median": float(np.median(cuts[:, 0])) if len(cuts) else None,
        "start_err_ms_max_abs": float(np.abs(cuts[:, 0]).max()) if len(cuts) else None,
        "end_err_ms_median": float(np.median(cuts[:, 1])) if len(cuts) else None,
        "end_err_ms_max_abs": float(np.abs(cuts[:, 1]).max()) if len(cuts) else None,
    }
    return {"trials": len(results), "failed": len(results) - len(ok),
            "failures": {r.name: r.error for r in results if r.error is not None},
            "channels": per, "speed": speed(results)}


def speed(results: list[TrialResult]) -> dict[str, Any]:
    ok = [r for r in results if r.error is None and r.align_s]
    rec_s = sum(r.duration_s for r in ok)
    align_s = sum(r.align_s or 0.0 for r in ok)
    out: dict[str, Any] = {"recording_s": rec_s, "align_s": align_s,
                           "align_x_real_time": rec_s / align_s if align_s else None}
    read = [r for r in ok if r.read_s is not None]
    if read:
        total = sum((r.read_s or 0.0) + (r.align_s or 0.0) for r in read)
        out["read_s"] = sum(r.read_s or 0.0 for r in read)
        out["read_align_x_real_time"] = sum(r.duration_s for r in read) / total
    return out


def _fmt(s: dict[str, Any]) -> str:
    if not s["n"]:
        return f"{'—':>17}"
    return f"{s['median_ms']:7.3f} /{s['max_ms']:8.3f}"


def _verdict(s: dict[str, Any]) -> str:
    return "  -   " if s["pass"] is None else ("PASS  " if s["pass"] else "MISS  ")


def print_summary(title: str, summary: dict[str, Any]) -> None:
    print(f"\n{title}: {summary['trials']} trials, {summary['failed']} failed")
    print(f"{'channel':8} {'ref':>3} | {'offset err ms med/max':>21} {'':6}| "
          f"{'zero err ms med/max':>19} {'':6}| {'baseline xcorr ms':>17} | drift err ppm"
          f" | fit σ ms")
    for ch, s in summary["channels"].items():
        if ch == "kinect_taps_only":
            if s["n"]:
                print(f"kinect from its taps alone (before the hand-path fit): offset err ms "
                      f"{_fmt(s)}")
            continue
        if ch == "cycles":
            if s["cycles"]:
                print(f"cycles: labels and count as simulated in {s['trials_with_truth_labels']}"
                      f"/{summary['trials'] - summary['failed']} trials; cut vs simulated "
                      f"contact over {s['cycles']} cycles: start {s['start_err_ms_median']:+.1f}"
                      f" ms median, {s['start_err_ms_max_abs']:.1f} ms worst; end "
                      f"{s['end_err_ms_median']:+.1f} ms median, {s['end_err_ms_max_abs']:.1f} "
                      f"ms worst")
            continue
        d = s["drift_ppm"]
        drift = f"{d['median']:6.2f} / {d['max']:6.2f}" if d["n"] else "   —"
        sig = s["fit_sigma_ms_median"]
        print(f"{ch:8} {s['reference_in']:3d} | {_fmt(s['offset']):>21} {_verdict(s['offset'])}| "
              f"{_fmt(s['zero']):>19} {_verdict(s['zero'])}| {_fmt(s['baseline_offset']):>17} | "
              f"{drift:>15} | {sig:.3f}" if sig is not None else "")
    for name, msg in summary["failures"].items():
        print(f"  FAILED {name}: {msg}")


def print_worst(results: list[TrialResult], k: int = 3) -> None:
    rows = [(abs(e), r.name, ch, kind) for r in results
            for kind, errs in (("offset", r.offset_err_s), ("zero", r.zero_err_s))
            for ch, e in errs.items()]
    for err, name, ch, kind in sorted(rows, reverse=True)[:k]:
        print(f"  worst: {name} {ch} {kind} error {err * 1e3:.3f} ms")


def print_speed(title: str, sp: dict[str, Any]) -> None:
    x = sp["align_x_real_time"]
    if x is None:
        return
    verdict = "PASS" if x >= SPEED_TARGET_X else "MISS"
    print(f"{title}: align() {sp['recording_s']:.1f} s of recording in {sp['align_s']:.2f} s "
          f"-> {x:.0f}x real time (target >= {SPEED_TARGET_X:.0f}x: {verdict})")
    if "read_align_x_real_time" in sp:
        y = sp["read_align_x_real_time"]
        print(f"{title}: read_recording + align {sp['read_s'] + sp['align_s']:.2f} s "
              f"-> {y:.0f}x real time ({'PASS' if y >= SPEED_TARGET_X else 'MISS'})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials-sweep", type=int, default=60, help="random trials (default 60)")
    ap.add_argument("--dataset", type=Path, default=None,
                    help="use the *.raw.mcap files in DIR instead of simulating the 21 trials")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="write all numbers")
    ap.add_argument("--kinect-noise-mm", type=float, default=None,
                    help="simulate the Kinect with this joint noise σ instead of its own "
                         f"({DEVICE_SPECS['kinect'].position_noise_m * 1e3:g} mm), to see "
                         "where the data rather than the method limits the skeleton clock")
    ap.add_argument("--repeats", type=int, default=3,
                    help="time align() on the dataset trials as the best of this many calls")
    args = ap.parse_args()
    t_start = time.perf_counter()
    specs = None
    if args.kinect_noise_mm is not None:
        specs = {"kinect": replace(DEVICE_SPECS["kinect"],
                                   position_noise_m=args.kinect_noise_mm * 1e-3)}
        print(f"Kinect joint noise σ set to {args.kinect_noise_mm:g} mm")
    align(simulated_recording(TRAINING_SETUPS[0], 1, 0))  # warm-up, not timed
    if args.dataset is not None:
        data, data_title = run_files(args.dataset, args.repeats), f"dataset {args.dataset}"
    else:
        data = run_simulated(dataset_trials(), "21 trials", repeats=args.repeats, specs=specs)
        data_title = "21-trial dataset (simulated, seed 0, default clocks)"
    params = sweep_params(args.trials_sweep)
    sweep = run_simulated([(f"sweep{i:03d}_{p['setup']}_t{p['trial']}_s{p['seed']}", p["setup"],
                            p["trial"], p["seed"]) for i, p in enumerate(params)],
                          "sweep", [p["clocks"] for p in params], specs=specs)
    summaries = {"dataset": summarise(data), "sweep": summarise(sweep)}
    print(f"targets: |error| median <= {MEDIAN_TARGET_MS} ms, max <= {MAX_TARGET_MS} ms; "
          f"'ref' = trials where the channel was the reference (its offset is 0 by definition)")
    print_summary(data_title, summaries["dataset"])
    print_worst(data)
    if sweep:
        print_summary(f"sweep of {len(sweep)} random clocks (numpy seed {SWEEP_SEED})",
                      summaries["sweep"])
        print_worst(sweep)
    print()
    print_speed(f"dataset (best of {args.repeats})", summaries["dataset"]["speed"])
    print_speed("sweep (single calls)", summaries["sweep"]["speed"])
    print(f"bench wall time: {time.perf_counter() - t_start:.1f} s")
    if args.json is not None:
        sweep_cfg = [{**p, "clocks": {d: asdict(c) for d, c in p["clocks"].items()}}
                     for p in params]
        args.json.write_text(json.dumps({
            "targets": {"median_ms": MEDIAN_TARGET_MS, "max_ms": MAX_TARGET_MS,
                        "speed_x": SPEED_TARGET_X},
            "summary": summaries, "sweep_params": sweep_cfg,
            "trials": {"dataset": [asdict(r) for r in data],
                       "sweep": [asdict(r) for r in sweep]},
        }, indent=1))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
