"""MOSAIC control step: hand-written stacked numpy against the gmr package, same models, one run.

Fits the thesis' three modules (Table 4.2 clusters, simulated trials 1–3 of seed 0; each
forward and inverse model sized by a BIC scan, as the trainer does), then replays held-out
cycles (seed 1) through ``MosaicController.step`` for ``--steps`` steps, and through the same
step computed with gmr 2.0.3 (``to_probability_density`` of the forward models' marginals:
over (Δs_t, s_{t−1}, τ_{t−1}) for Eq. 4.4's likelihoods, and over (Δs_t, s_{t−1}) beside it
for the turn test's ln p(τ_{t−1} | Δs_t, s_{t−1}),
``predict`` for each inverse model's GMR, the same low-pass) for ``--baseline-steps`` steps.
Prints the scan times, steps/s for both, the ratio, and how far their commands, their
responsibilities and their turn statistics differ.
Target: ≥ 10,000 steps/s, 100 × the 100 Hz control rate.

    python -m bench.controller_step [--steps 20000] [--baseline-steps 300] [--thesis-sizes]
                                    [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from learning.mosaic import Module, MosaicController, fit_module
from services.sim.bottle.demonstration import make_bottle_demonstration, table_4_2_groups

TARGET_STEPS_PER_S = 10_000.0


def cycle_array(setup: str, trial: int, index: int, seed: int) -> np.ndarray:
    """Cycle ``index`` of a simulated trial as (n, 3): s rad, τ N·m, F N at 100 Hz."""
    return make_bottle_demonstration(setup, trial, seed).cycle_signals(index)


def thesis_clusters(seed: int, trials: tuple[int, ...]) -> list[list[np.ndarray]]:
    """Table 4.2's three clusters of cycles."""
    return table_4_2_groups(seed, trials)


class GmrMosaic:
    """The same MOSAIC step written on gmr.GMM (the baseline)."""

    def __init__(self, modules: list[Module], alpha: float) -> None:
        import gmr

        def as_gmr(model: Any, dims: list[int] | None = None) -> Any:
            priors, means, covs = model.physical_parameters()
            if dims is not None:  # a marginal: the same components over fewer dimensions
                means, covs = means[:, dims], covs[:, dims][:, :, dims]
            return gmr.GMM(len(priors), priors=priors, means=means, covariances=covs)

        self.motion_torque = [as_gmr(m.forward, [0, 1, 2]) for m in modules]
        self.motion = [as_gmr(m.forward, [0, 1]) for m in modules]
        self.inverse = [as_gmr(m.inverse) for m in modules]
        self.turn_floors = np.array([np.quantile(m.torque_train_ll, 0.001) for m in modules])
        self.alpha = alpha
        self.lam: np.ndarray | None = None
        self.shortfall: list[float] = []

    def reset(self) -> None:
        self.lam = None
        self.shortfall = []

    def step(self, s_t: float, s_prev: float, a_prev: np.ndarray,
             s_target: float) -> tuple[np.ndarray, np.ndarray, float]:
        eta = np.array([[s_t - s_prev, s_prev, a_prev[0], a_prev[1]]])  # FORWARD_COLUMNS
        # the forward densities with the grip marginalised out, as the controller weighs them
        p = np.array([g.to_probability_density(eta[:, :3])[0] for g in self.motion_torque])
        raw = p / p.sum()  # Eq. 4.4 as written, in linear densities
        lam = raw if self.lam is None else self.lam + self.alpha * (raw - self.lam)
        self.lam = lam / lam.sum()
        torque_ll = np.log([a / b.to_probability_density(eta[:, :2])[0]
                            for a, b in zip(p, self.motion, strict=True)])
        self.shortfall.append(float((self.turn_floors - torque_ll).min()))
        x = np.array([[s_t, s_target, a_prev[0], a_prev[1]]])
        acts = np.array([g.predict([0, 1, 2, 3], x)[0] for g in self.inverse])
        return self.lam @ acts, self.lam, float(np.mean(self.shortfall))


def step_inputs(cycles: list[np.ndarray], n: int) -> list[tuple[bool, float, float,
                                                                 np.ndarray, float]]:
    """``n`` steps along the cycles, repeated as needed: (reset first, s_t, s_prev, a_prev,
    s_target)."""
    out: list[tuple[bool, float, float, np.ndarray, float]] = []
    while len(out) < n:
        for c in cycles:
            for t in range(1, len(c) - 1):
                out.append((t == 1, float(c[t, 0]), float(c[t - 1, 0]), c[t - 1, 1:].copy(),
                            float(c[t + 1, 0])))
                if len(out) == n:
                    return out
    return out


THESIS_SIZES = (25, 40, 15)  # §4.3.3: Gaussians per cluster chosen by the thesis' BIC


def run(n_steps: int, n_baseline: int, thesis_sizes: bool = False) -> dict[str, Any]:
    train = thesis_clusters(0, (1, 2, 3))
    fits = []
    t_all = time.perf_counter()
    modules = []
    for i, cycles in enumerate(train):
        t0 = time.perf_counter()
        m = fit_module(cycles, name=f"cluster_{i + 1}",
                       n_components=THESIS_SIZES[i] if thesis_sizes else None)
        modules.append(m)
        fs, isel = m.forward_selection, m.inverse_selection
        fits.append({"module": m.name, "cycles": len(cycles),
                     "forward_rows": int(len(m.forward_train_ll)),
                     "forward_k": m.forward.n_components, "inverse_k": m.inverse.n_components,
                     "forward_cv_best": fs.cv_best if fs else None,
                     "inverse_cv_best": isel.cv_best if isel else None,
                     "forward_cv_agrees": fs.cv_agrees if fs else None,
                     "inverse_cv_agrees": isel.cv_agrees if isel else None,
                     "forward_scan_s": fs.fit_s if fs else 0.0,
                     "inverse_scan_s": isel.fit_s if isel else 0.0,
                     "module_s": time.perf_counter() - t0})
    fit_total_s = time.perf_counter() - t_all

    ctl = MosaicController(rf_cutoff_hz=2.0).fit(modules)
    held_out = [c for cs in thesis_clusters(1, (1, 2)) for c in cs]
    inputs = step_inputs(held_out, n_steps)
    for first, s_t, s_prev, a_prev, s_target in inputs[:500]:  # warm-up
        if first:
            ctl.reset()
        ctl.step(s_t, s_prev, a_prev, s_target)
    t0 = time.perf_counter()
    for first, s_t, s_prev, a_prev, s_target in inputs:
        if first:
            ctl.reset()
        ctl.step(s_t, s_prev, a_prev, s_target)
    ours_s = time.perf_counter() - t0

    base = GmrMosaic(modules, ctl.alpha_)
    sub = inputs[:n_baseline]
    t0 = time.perf_counter()
    base_out = []
    with np.errstate(invalid="ignore", divide="ignore"):
        for first, s_t, s_prev, a_prev, s_target in sub:
            if first:
                base.reset()
            base_out.append(base.step(s_t, s_prev, a_prev, s_target))
    gmr_s = time.perf_counter() - t0
    ours_out = []
    for first, s_t, s_prev, a_prev, s_target in sub:
        if first:
            ctl.reset()
        st = ctl.step(s_t, s_prev, a_prev, s_target)
        ours_out.append((st.action, st.responsibilities, ctl.turn_shortfall_nats))
    pairs = list(zip(ours_out, base_out, strict=True))
    a_diff = max(float(np.max(np.abs(o[0] - b[0]))) for o, b in pairs)
    l_diff = max(float(np.max(np.abs(o[1] - b[1]))) for o, b in pairs)
    t_diff = max(abs(o[2] - b[2]) for o, b in pairs)
    ours_rate, gmr_rate = n_steps / ours_s, n_baseline / gmr_s
    return {
        "sizes": "thesis" if thesis_sizes else "bic", "fits": fits, "fit_total_s": fit_total_s,
        "components": {"forward": sum(m.forward.n_components for m in modules),
                       "inverse": sum(m.inverse.n_components for m in modules)},
        "steps": n_steps, "ours_steps_per_s": ours_rate, "ours_us_per_step": 1e6 / ours_rate,
        "baseline_steps": n_baseline, "gmr_steps_per_s": gmr_rate,
        "gmr_us_per_step": 1e6 / gmr_rate, "ratio": ours_rate / gmr_rate,
        "max_action_diff": a_diff, "max_responsibility_diff": l_diff,
        "max_turn_statistic_diff": t_diff,
        "target_steps_per_s": TARGET_STEPS_PER_S, "pass": ours_rate >= TARGET_STEPS_PER_S,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000, help="steps timed (default 20000)")
    ap.add_argument("--baseline-steps", type=int, default=300,
                    help="steps timed with gmr, ~10 ms each (default 300)")
    ap.add_argument("--thesis-sizes", action="store_true",
                    help="skip the BIC scans: 25, 40, 15 components per cluster (§4.3.3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    if args.steps < 1 or args.baseline_steps < 1:
        ap.error("--steps and --baseline-steps must be ≥ 1")
    r = run(args.steps, args.baseline_steps, args.thesis_sizes)
    if args.json:
        print(json.dumps(r))
        return
    print(f"{'module':10} {'cycles':>6} {'rows':>5} {'K fwd':>5} {'K inv':>5} "
          f"{'CV fwd':>7} {'CV inv':>7} {'scan fwd s':>10} {'scan inv s':>10} {'module s':>8}")
    for f in r["fits"]:
        print(f"{f['module']:10} {f['cycles']:6} {f['forward_rows']:5} {f['forward_k']:5} "
              f"{f['inverse_k']:5} {_cv(f['forward_cv_best'], f['forward_cv_agrees']):>7} "
              f"{_cv(f['inverse_cv_best'], f['inverse_cv_agrees']):>7} "
              f"{f['forward_scan_s']:10.1f} {f['inverse_scan_s']:10.1f} {f['module_s']:8.1f}")
    what = "fixed thesis sizes, no scan" if r["sizes"] == "thesis" else "BIC scans + final fits"
    print(f"fit, all modules ({what}): {r['fit_total_s']:.1f} s "
          "(CV column: the CV optimum; '=' when BIC's K is within one s.e. of it)")
    c = r["components"]
    print(f"components stacked: {c['forward']} forward, {c['inverse']} inverse")
    print(f"ours: {r['ours_steps_per_s']:,.0f} steps/s ({r['ours_us_per_step']:.1f} µs/step, "
          f"{r['steps']} steps)  {'PASS' if r['pass'] else 'MISS'} vs >= "
          f"{TARGET_STEPS_PER_S:,.0f}")
    print(f"gmr:  {r['gmr_steps_per_s']:,.0f} steps/s ({r['gmr_us_per_step']:.0f} µs/step, "
          f"{r['baseline_steps']} steps)")
    print(f"ratio ours / gmr: {r['ratio']:.0f}x; max |Δ action| {r['max_action_diff']:.1e}, "
          f"max |Δ λ| {r['max_responsibility_diff']:.1e}, max |Δ turn statistic| "
          f"{r['max_turn_statistic_diff']:.1e} nats")


def _cv(best: int | None, agrees: bool | None) -> str:
    return "-" if best is None else f"{best}{'=' if agrees else '≠'}"


if __name__ == "__main__":
    main()
