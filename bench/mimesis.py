"""Motion primitives (thesis ch. 5) measured end to end: recognition, speed, Tables 5.1-5.4.

1. Collect the four primitives × 5 demonstrations through the Kinect process and the
   recorder (``pbdlab collect boxes``, seed 0) and 5 more of each with another seed (held out).
2. Train (``train_boxes``): the time to fit the four HMMs from the recordings, against the
   same fits with diagonal covariances in the same run (the target: under 10 s).
3. Recognition of the 20 held-out demonstrations (target ≥ 95 %).
4. Generation of one motion, median of 50 (target under 50 ms), and mixing one proto-symbol,
   its means in the palms' positions (as the controller does) against in the joint angles.
   Then the palm gap's change from the grasp to the end of each mixture's generated motion
   (forward kinematics) for the two: the joint angles' average opens the palms as it lifts.
5. Effects: Tables 5.1 and 5.3 (coefficients 1, 0.8, 0.5, 0.2, 0 between small/big and
   high/low, executed on the two-arm robot), the regressions (Figs. 5-6, 5-9), and four unseen
   sizes and heights lifted with the inferred coefficients (Tables 5.2, 5.4: the thesis lifted
   all eight).

    python -m bench.mimesis [--work DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from learning.arm_kinematics import grasp_estimate, palm_positions
from learning.generation import generate
from learning.hmm import LeftToRightHMM
from learning.mixing import MixingCoordinates, mix
from services.app.boxes import (
    EFFECT_COEFFICIENTS,
    infer,
    lift_box,
    measure_effects,
    recognize_file,
)
from services.controller.boxes import GENERATE_SAMPLES, MIXING_COORDINATES
from services.sim.boxes.demonstration import BOX_TASKS
from services.trainer.boxes import (
    load_boxes_model,
    quiet_hmmlearn,
    read_motion,
    train_boxes,
)

THESIS_SIZES_CM = (27.0, 30.0, 36.0, 40.0)  # Table 5.2
THESIS_HEIGHTS_CM = (50.0, 55.0, 60.0, 63.0)  # Table 5.4 (the iCub's)


def _log(text: str, done: int | None = None, total: int | None = None) -> None:
    print(text, file=sys.stderr, flush=True)


def _collect(out: Path, seed: int) -> None:
    cmd = [sys.executable, "-m", "services.cli", "collect", "boxes", "--out", str(out),
           "--speed", "max", "--seed", str(seed)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"collect failed: {res.stderr[-1000:]}")


def _fit_times(train_dir: Path, n_states: int) -> dict[str, float]:
    """Fit time of the four HMMs, full against diagonal covariances, same sequences."""
    by: dict[str, list[np.ndarray]] = {}
    for f in sorted(train_dir.glob("*.raw.mcap")):
        m = read_motion(f)
        by.setdefault(m.primitive, []).extend(m.versions)
    out = {}
    with threadpool_limits(1), quiet_hmmlearn():
        for cov in ("full", "diag"):
            t0 = time.perf_counter()
            for seqs in by.values():
                LeftToRightHMM(n_states=n_states, covariance_type=cov).fit(seqs)
            out[cov] = time.perf_counter() - t0
    return out


def _median_ms(call: Any, n: int = 50) -> float:
    times = []
    for i in range(n):
        t1 = time.perf_counter()
        call(i)
        times.append(time.perf_counter() - t1)
    return 1e3 * float(np.median(times))


def _gap_opening_cm(hmms: list[LeftToRightHMM], c: float,
                    coordinates: MixingCoordinates | None) -> float:
    """How much the palms open from the grasp (``grasp_estimate``'s frame) to the end of the
    generated motion of the mixture (c, 1 − c), cm, by forward kinematics."""
    q = generate(mix(hmms, [c, 1.0 - c], coordinates=coordinates),
                 n_samples=GENERATE_SAMPLES, random_state=0)
    palms = palm_positions(q)
    gap = palms[:, 0, 1] - palms[:, 1, 1]
    return 100.0 * float(gap[-1] - gap[grasp_estimate(q)["frame"]])


def _unseen(lo: float, hi: float) -> list[float]:
    """Four targets inside the measured range, as Tables 5.2/5.4 chose theirs."""
    return [float(v) for v in np.round(lo + (hi - lo) * np.array([0.15, 0.4, 0.6, 0.85]), 1)]


def run(args: argparse.Namespace) -> dict[str, Any]:
    work = Path(args.work or tempfile.mkdtemp(prefix="pbdlab_bench_mimesis_"))
    train_dir, held_dir, model_dir = work / "train", work / "held", work / "model"
    res: dict[str, Any] = {"work": str(work)}
    t0 = time.perf_counter()
    if not train_dir.exists():
        _collect(train_dir, 0)
    if not held_dir.exists():
        _collect(held_dir, 1)
    res["collect_s"] = time.perf_counter() - t0
    _log(f"collected in {res['collect_s']:.0f} s")
    rep = train_boxes(train_dir, model_dir, seed=0)
    res["train"] = {k: rep[k] for k in ("n_states", "states_cv_choice", "read_s", "cv_s",
                                        "fit_s", "stress", "stress1", "classical_stress1",
                                        "negative_eigen_fraction")}
    res["fit_times"] = _fit_times(train_dir, rep["n_states"])
    _log(f"fit {res['fit_times']['full']:.2f} s full, {res['fit_times']['diag']:.2f} s diag")
    model = load_boxes_model(model_dir)
    hits = []
    for f in sorted(held_dir.glob("*.raw.mcap")):
        got = recognize_file(model, f)
        want = BOX_TASKS[got["setup"]].label
        hits.append({"file": f.name, "recognized": got["recognized"], "ok": got["recognized"]
                     == want})
    res["recognition"] = {"accuracy": float(np.mean([h["ok"] for h in hits])),
                          "n": len(hits), "results": hits}
    _log(f"recognition {100 * res['recognition']['accuracy']:.0f} % of {len(hits)}")
    sizes = [model.hmms["small"], model.hmms["big"]]
    hmm = mix(sizes, [0.5, 0.5], coordinates=MIXING_COORDINATES)
    res["generate_ms_median"] = _median_ms(
        lambda i: generate(hmm, n_samples=GENERATE_SAMPLES, random_state=i))
    res["mix_ms_median"] = {
        "palms": _median_ms(lambda i: mix(sizes, [0.5, 0.5], coordinates=MIXING_COORDINATES)),
        "joints": _median_ms(lambda i: mix(sizes, [0.5, 0.5]))}
    _log(f"generate {res['generate_ms_median']:.1f} ms")
    res["gap_opening_cm"] = {
        f"{a}/{b}": {space: [_gap_opening_cm([model.hmms[a], model.hmms[b]], c, coords)
                             for c in EFFECT_COEFFICIENTS]
                     for space, coords in (("joints", None), ("palms", MIXING_COORDINATES))}
        for a, b in (("small", "big"), ("high", "low"))}
    if not args.no_robot:
        res["effects"] = {}
        for kind, pair in (("size", ("small", "big")), ("height", ("high", "low"))):
            t1 = time.perf_counter()
            table, details = measure_effects(model, pair, kind, progress=_log)
            entry: dict[str, Any] = {"pair": list(pair), "coefficients": table.coefficient_a
                                     .tolist(), "effect_cm": [None if math.isnan(e) else e
                                                              for e in table.effect],
                                     "measure_s": time.perf_counter() - t1}
            ok = ~np.isnan(table.effect)
            if ok.sum() >= 2:
                _, reg = infer(table, float(np.nanmean(table.effect)))
                entry["regression"] = {"intercept": reg.intercept, "slope": reg.slope,
                                       "r2": reg.r2, "n": reg.n}
                lo, hi = float(np.nanmin(table.effect)), float(np.nanmax(table.effect))
                runs = []
                for target in _unseen(lo, hi):
                    r = lift_box(model, table, kind, target / 100.0)
                    runs.append({"target_cm": target, "coefficients": r["coefficients"],
                                 "success": r["success"], "failure": r["failure"],
                                 "lifted_m": r["lifted_m"]})
                    _log(f"  {kind} {target} cm: {r['coefficients']} -> "
                         f"{'lifted' if r['success'] else r['failure']}")
                entry["unseen"] = runs
            res["effects"][kind] = entry
    return res


def report(res: dict[str, Any]) -> str:
    tr, ft = res["train"], res["fit_times"]
    lines = [
        f"training: {tr['n_states']} states (5-fold CV prefers {tr['states_cv_choice']}); "
        f"fitting the four HMMs {tr['fit_s']:.2f} s (target < 10 s; read {tr['read_s']:.2f} s, "
        f"CV {tr['cv_s']:.1f} s)",
        f"hmmlearn fit, same sequences: full covariance {ft['full']:.2f} s, diagonal "
        f"{ft['diag']:.2f} s ({ft['full'] / ft['diag']:.1f}x)",
        f"proto-symbol space: stress-1 {tr['stress1']:.2e} (classical MDS "
        f"{tr['classical_stress1']:.2e}), negative eigenvalue fraction "
        f"{tr['negative_eigen_fraction']:.3f}",
        f"recognition of held-out demonstrations: {100 * res['recognition']['accuracy']:.0f} % "
        f"of {res['recognition']['n']} (target ≥ 95 %)",
        f"generating one motion: {res['generate_ms_median']:.1f} ms median (target < 50 ms); "
        f"mixing its proto-symbol {res['mix_ms_median']['palms']:.1f} ms in the palms' "
        f"positions, {res['mix_ms_median']['joints']:.1f} ms in the joint angles",
        "palm gap opening from the grasp to the end of the generated motion (cm), at "
        + "/".join(f"{c:g}" for c in EFFECT_COEFFICIENTS) + ":",
    ]
    for pair, by in res["gap_opening_cm"].items():
        lines.append(f"  {pair}: mixed in the joint angles "
                     + "/".join(f"{v:.1f}" for v in by["joints"])
                     + "; in the palms' positions " + "/".join(f"{v:.1f}" for v in by["palms"]))
    for kind, e in res.get("effects", {}).items():
        a, b = e["pair"]
        lines.append(f"\nTable 5.{1 if kind == 'size' else 3} ({kind}, cm):")
        for c, v in zip(e["coefficients"], e["effect_cm"], strict=True):
            lines.append(f"  {c:.1f} ({a}) {1 - c:.1f} ({b})   "
                         f"{'not lifted' if v is None else f'{v:.1f}'}")
        if "regression" in e:
            r = e["regression"]
            lines.append(f"  regression: effect = {r['intercept']:.1f} + {r['slope']:.1f}·c({a})"
                         f", R² {r['r2']:.3f} over {r['n']} mixtures")
            lines.append(f"Table 5.{2 if kind == 'size' else 4} (unseen {kind}s):")
            for u in e["unseen"]:
                cs = ", ".join(f"{k} {v:.2f}" for k, v in u["coefficients"].items())
                lines.append(f"  {u['target_cm']:.1f} cm: {cs} -> "
                             f"{'lifted and held' if u['success'] else u['failure']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=None,
                    help="folder for the recordings and the model (kept; reused if present)")
    ap.add_argument("--no-robot", action="store_true", help="skip the effects (Tables 5.1-5.4)")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    res = run(args)
    print(report(res))
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
