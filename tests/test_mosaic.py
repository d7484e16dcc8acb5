"""MOSAIC modules and controller (learning/mosaic.py) on simulated bottle-cap cycles.

The clusters are the thesis' (Table 4.2): cluster 1 = b4c3_1; cluster 2 = b2c3_1, b3c1_1 …
b3c4_1 and b4c3_2..4; cluster 3 = b1c3_1 and cycles 2–4 of the other setups. Modules are
trained on seed 0; held-out cycles come from seed 1.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from learning.errors import NotFittedError
from learning.gmm import GMM
from learning.mosaic import (
    Module,
    MosaicController,
    Step,
    fit_module,
    forward_rows,
    inverse_rows,
    task_log_likelihood,
    torque_log_likelihood,
)
from services.sim.bottle.demonstration import make_bottle_demonstration, table_4_2_groups


def _cycle(setup: str, trial: int, index: int, seed: int = 0) -> np.ndarray:
    return make_bottle_demonstration(setup, trial, seed).cycle_signals(index)


def _clusters(seed: int, trials: tuple[int, ...]) -> list[list[np.ndarray]]:
    return table_4_2_groups(seed, trials)


@pytest.fixture(scope="module")
def modules() -> list[Module]:
    # Fixed sizes keep the fixture fast; the BIC scan has its own test.
    sizes = [(10, 6), (10, 10), (20, 8)]
    return [fit_module(cs, name=f"cluster_{i + 1}", n_components=k)
            for i, (cs, k) in enumerate(zip(_clusters(0, (1, 2, 3)), sizes, strict=True))]


@pytest.fixture(scope="module")
def held_out() -> list[list[np.ndarray]]:
    return _clusters(1, (1, 2))


def _run(ctl: MosaicController, cycle: np.ndarray) -> list[Step]:
    """Replay a cycle: the target is the demonstrated next displacement."""
    ctl.reset()
    return [ctl.step(cycle[t, 0], cycle[t - 1, 0], cycle[t - 1, 1:], cycle[t + 1, 0])
            for t in range(1, len(cycle) - 1)]


def test_training_rows_follow_the_thesis_layout() -> None:
    c = np.array([[0.0, 1.0, 10.0], [0.1, 2.0, 20.0], [0.3, 3.0, 30.0], [0.6, 4.0, 40.0]])
    np.testing.assert_array_equal(forward_rows(c)[0], [0.1, 0.0, 1.0, 10.0])
    np.testing.assert_array_equal(inverse_rows(c)[0], [0.1, 0.3, 1.0, 10.0, 2.0, 20.0])
    assert forward_rows(c).shape == (3, 4) and inverse_rows(c).shape == (2, 6)
    # what modules fit: the displacement per tick first (FORWARD_COLUMNS)
    np.testing.assert_allclose(forward_rows(c, increments=True)[1], [0.2, 0.1, 2.0, 20.0])


def test_modules_fit_the_forward_model_on_the_displacement_per_tick(
        modules: list[Module]) -> None:
    # Δs_t, not s_t: the z-scoring and the covariance floor then act on the motion of a tick,
    # not on a whole turn, and the forward model sees how far the cap moved. Fitted on s_t,
    # the same rows leave s_t several times the spread given the inputs.
    cycle = _cycle("b3c2", 3, 2, seed=1)
    step = np.diff(cycle[:, 0])
    moving = step > 0.005
    spread = []
    for m in modules:
        assert m.forward_increments
        rows = m.forward_rows(cycle)
        np.testing.assert_allclose(rows[:, 0], step)
        _, cov = m.forward.predict(rows[:, 1:], return_cov=True)
        spread.append(np.median(np.sqrt(cov[moving, 0, 0])))
        assert spread[-1] < 0.25 * np.median(step[moving])
    own = _clusters(0, (1, 2, 3))[2]
    absolute = GMM(20, input_dims=(1, 2, 3)).fit(np.vstack([forward_rows(c) for c in own]))
    _, cov = absolute.predict(forward_rows(cycle)[:, 1:], return_cov=True)
    assert np.median(np.sqrt(cov[moving, 0, 0])) > 4 * spread[2]


def test_step_is_eq_4_4_and_4_5_over_the_modules_gmms(modules: list[Module],
                                                      held_out: list[list[np.ndarray]]) -> None:
    cycle = held_out[1][0]
    steps = _run(MosaicController(rf_cutoff_hz=None).fit(modules), cycle)
    # Eq. 4.4 over the forward models with the grip marginalised out
    ll = np.stack([task_log_likelihood(m.forward, m.forward_rows(cycle)[:-1]) for m in modules],
                  axis=1)
    np.testing.assert_allclose([s.log_likelihoods for s in steps], ll, rtol=1e-12, atol=1e-9)
    lam = np.exp(ll - ll.max(axis=1, keepdims=True))
    lam /= lam.sum(axis=1, keepdims=True)
    np.testing.assert_allclose([s.responsibilities for s in steps], lam, atol=1e-12)
    queries = inverse_rows(cycle)[:, :4]
    action = sum(lam[:, [k]] * m.inverse.predict(queries) for k, m in enumerate(modules))
    np.testing.assert_allclose([s.action for s in steps], action, rtol=0, atol=1e-9)


def test_responsibilities_sum_to_one(modules: list[Module],
                                     held_out: list[list[np.ndarray]]) -> None:
    ctl = MosaicController().fit(modules)
    for cycle in (held_out[0][0], held_out[1][3], held_out[2][5]):
        lam = np.array([s.responsibilities for s in _run(ctl, cycle)])
        assert lam.shape[1] == 3 and (lam >= 0).all()
        np.testing.assert_allclose(lam.sum(axis=1), 1.0, atol=1e-12)


def test_held_out_b4c3_first_cycle_is_taken_by_cluster_1(
        modules: list[Module], held_out: list[list[np.ndarray]]) -> None:
    ctl = MosaicController().fit(modules)
    for cycle in held_out[0]:  # b4c3_1, trials 1 and 2 of seed 1
        lam = np.array([s.responsibilities for s in _run(ctl, cycle)]).mean(axis=0)
        assert lam.argmax() == 0 and lam[0] > 0.5


def test_held_out_b1c3_cycles_are_taken_by_cluster_3(modules: list[Module]) -> None:
    ctl = MosaicController().fit(modules)
    for k in (1, 3):
        lam = np.array([s.responsibilities for s in _run(ctl, _cycle("b1c3", 2, k, seed=1))])
        # the grip ramp every bottle shares splits λ at the start of the cycle
        assert lam.mean(axis=0).argmax() == 2 and lam.mean(axis=0)[2] > 0.5


def test_whole_cycle_evidence_picks_the_cluster_it_came_from(
        modules: list[Module], held_out: list[list[np.ndarray]]) -> None:
    # Phases shared by all bottles (the grip ramp, turning at kinetic friction) split λ within
    # a cycle, but the summed forward log-likelihood ranks the own module first.
    ctl = MosaicController(rf_cutoff_hz=None).fit(modules)
    for k, cycles in enumerate(held_out):
        for cycle in cycles[::4]:
            evidence = np.sum([s.log_likelihoods for s in _run(ctl, cycle)], axis=0)
            assert evidence.argmax() == k


def test_low_pass_makes_responsibilities_change_slowly(
        modules: list[Module], held_out: list[list[np.ndarray]]) -> None:
    cycle = held_out[1][0]
    raw = np.array([s.responsibilities for s in
                    _run(MosaicController(rf_cutoff_hz=None).fit(modules), cycle)])
    ctl = MosaicController(rf_cutoff_hz=2.0).fit(modules)
    lam = np.array([s.responsibilities for s in _run(ctl, cycle)])
    alpha = 1.0 - np.exp(-2.0 * np.pi * 2.0 / 100.0)
    assert ctl.alpha_ == pytest.approx(alpha)
    assert np.abs(np.diff(raw, axis=0)).max() > 2 * alpha  # unfiltered, λ jumps
    assert np.abs(np.diff(lam, axis=0)).max() <= alpha + 1e-12
    # First-order recurrence λ_t = λ_{t−1} + α (λ_raw,t − λ_{t−1}), starting from λ_raw,0.
    np.testing.assert_allclose(lam[0], raw[0])
    np.testing.assert_allclose(lam[1:], lam[:-1] + alpha * (raw[1:] - lam[:-1]), atol=1e-12)


def test_outside_trips_on_tenfold_torque_stops_and_latches_until_reset(
        modules: list[Module], held_out: list[list[np.ndarray]]) -> None:
    ctl = MosaicController().fit(modules)
    cycle = held_out[0][0].copy()
    cycle[:, 1] *= 10.0
    steps = _run(ctl, cycle)
    first = next(i for i, s in enumerate(steps) if s.outside)
    assert first < 30  # within 0.3 s of contact, while the torque ramps up
    assert all(s.outside for s in steps[first:]) and ctl.stopped
    assert all(np.array_equal(s.action, [0.0, 0.0]) for s in steps[first:])
    assert (steps[first].log_likelihoods < ctl.floors_).all()
    ctl.reset()
    assert not ctl.stopped and not ctl.step(0.0, 0.0, (0.0, 0.5), 0.0).outside


def test_a_short_glitch_is_not_outside_but_a_lasting_one_is(
        modules: list[Module], held_out: list[list[np.ndarray]]) -> None:
    cycle = held_out[2][0]
    for patience, stops in ((5, False), (1, True)):
        ctl = MosaicController(outside_patience=patience).fit(modules)
        steps = []
        for t in range(1, 80):
            s_t, s_prev = cycle[t, 0], cycle[t - 1, 0]
            # three bad ticks while the cap turns (a stuck cap under ten times the torque is
            # b4's first cycle; a turning one under it is no module's)
            a_prev = cycle[t - 1, 1:] * (10.0 if 60 <= t < 63 else 1.0)
            steps.append(ctl.step(s_t, s_prev, a_prev, cycle[t + 1, 0]))
        assert any((s.log_likelihoods < ctl.floors_).all() for s in steps)
        assert ctl.stopped is stops


def test_training_like_cycles_are_never_outside(modules: list[Module],
                                                held_out: list[list[np.ndarray]]) -> None:
    ctl = MosaicController().fit(modules)
    for cycles in held_out:
        for cycle in cycles:
            assert not any(s.outside for s in _run(ctl, cycle))


def test_controller_round_trips_through_npz_without_pickle(
        modules: list[Module], held_out: list[list[np.ndarray]], tmp_path: Path) -> None:
    ctl = MosaicController(rf_cutoff_hz=3.0, outside_margin_nats=50.0,
                           turn_margin_nats=25.0, turn_min_steps=15).fit(modules)
    path = tmp_path / "arrays.npz"
    np.savez(path, **ctl.to_arrays())
    with np.load(path, allow_pickle=False) as z:
        back = MosaicController.from_arrays(dict(z))
    assert back.names_ == ("cluster_1", "cluster_2", "cluster_3")
    assert back.rf_cutoff_hz == 3.0 and back.outside_margin_nats == 50.0
    assert back.turn_margin_nats == 25.0 and back.turn_min_steps == 15
    np.testing.assert_array_equal(back.floors_, ctl.floors_)
    np.testing.assert_array_equal(back.turn_floors_, ctl.turn_floors_)
    assert all(m.forward_increments for m in back.modules_)
    assert back.modules_[0].forward_selection is None
    cycle = held_out[2][1]
    for a, b in zip(_run(ctl, cycle), _run(back, cycle), strict=True):
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.responsibilities, b.responsibilities)


def test_single_gmm_baseline_is_one_module_on_all_cycles(
        held_out: list[list[np.ndarray]]) -> None:
    everything = [c for cs in _clusters(0, (1,)) for c in cs]
    base = fit_module(everything, name="all", n_components=(12, 12))
    ctl = MosaicController().fit([base])
    cycle = held_out[1][2]
    steps = _run(ctl, cycle)
    assert all(np.array_equal(s.responsibilities, [1.0]) for s in steps)
    np.testing.assert_allclose([s.action for s in steps],
                               base.inverse.predict(inverse_rows(cycle)[:, :4]), atol=1e-9)


def test_fit_module_sizes_models_by_bic_and_keeps_the_curves() -> None:
    cycles = [_cycle("b4c3", tr, 1) for tr in (1, 2, 3)]
    m = fit_module(cycles, name="cluster_1", candidates=(1, 2, 4, 6))
    assert m.forward_selection is not None and m.inverse_selection is not None
    assert m.forward.n_components == m.forward_selection.n_components
    assert m.inverse.n_components == m.inverse_selection.n_components
    assert m.forward_selection.grouped and m.forward_selection.n_folds == 3
    assert m.forward.n_components > 1  # a cycle's (s, τ, F) path is far from one Gaussian
    back = Module.from_arrays(m.to_arrays("x."), "x.")
    assert back.forward_selection is not None
    np.testing.assert_array_equal(back.forward_selection.cv_mean, m.forward_selection.cv_mean)


def test_unfitted_controller_raises_not_fitted() -> None:
    ctl = MosaicController()
    with pytest.raises(NotFittedError, match="not fitted"):
        ctl.step(0.0, 0.0, (0.0, 0.0), 0.0)
    with pytest.raises(NotFittedError):
        ctl.reset()
    with pytest.raises(NotFittedError):
        ctl.to_arrays()


def test_bad_input_raises_value_error_naming_what_was_wrong(modules: list[Module]) -> None:
    ctl = MosaicController().fit(modules)
    with pytest.raises(ValueError, match=r"a_prev: expected \(tau, F\), shape \(2,\)"):
        ctl.step(0.0, 0.0, (0.0, 1.0, 2.0), 0.0)
    with pytest.raises(ValueError, match="non-finite s_t, F_prev"):
        ctl.step(float("nan"), 0.0, (0.0, float("inf")), 0.0)
    good = _cycle("b3c2", 1, 1)
    bad = good.copy()
    bad[5, 2] = np.nan
    with pytest.raises(ValueError, match=r"cycles\[1\]: 1 row\(s\) with NaN.*row 5"):
        fit_module([good, bad], name="x", n_components=2)
    with pytest.raises(ValueError, match=r"cycles\[0\]: expected 3 columns, found 2"):
        fit_module([good[:, :2]], name="x", n_components=2)
    with pytest.raises(ValueError, match="non-empty sequence"):
        fit_module([], name="x", n_components=2)
    with pytest.raises(ValueError, match="at least one Module"):
        MosaicController().fit([])
    with pytest.raises(ValueError, match=r"rf_cutoff_hz must be a number in \(0, inf\) or None, "
                                         "got 0.0"):
        MosaicController(rf_cutoff_hz=0.0).fit(modules)
    wrong = Module("w", modules[0].forward,
                   GMM(2, input_dims=(0, 1)).fit(inverse_rows(good)), None, None,
                   modules[0].forward_train_ll)
    with pytest.raises(ValueError, match=r"modules\[0\] \(w\): the inverse model must condition"):
        MosaicController().fit([wrong])


def _replay_with_torque(ctl: MosaicController, cycle: np.ndarray,
                        torque: np.ndarray) -> list[Step]:
    ctl.reset()
    return [ctl.step(cycle[t, 0], cycle[t - 1, 0], (torque[t - 1], cycle[t - 1, 2]),
                     cycle[t + 1, 0]) for t in range(1, len(cycle) - 1)]


def test_a_cap_that_turns_with_no_torque_is_outside_over_the_turn(
        modules: list[Module], held_out: list[list[np.ndarray]]) -> None:
    # The motion of a held-out b3c2 phase-II cycle, felt with no torque: a cap without a
    # thread. In every demonstration turning took the thread's friction.
    cycle = held_out[2][0]
    free = np.full(len(cycle), 0.005)
    ctl = MosaicController().fit(modules)
    steps = _replay_with_torque(ctl, cycle, free)
    first = next(i for i, s in enumerate(steps) if s.outside) + 1  # the cycle's tick
    starts = int(np.argmax(cycle[:, 0] > 0.01))  # the cap starts to turn
    assert ctl.turn_min_steps <= first < starts + 30 and cycle[first, 0] < 0.5
    assert ctl.turn_shortfall_nats > ctl.turn_margin_nats
    # the turn test sees it on its own (the per-tick test all but switched off)
    alone = MosaicController(outside_margin_nats=1e6).fit(modules)
    assert any(s.outside for s in _replay_with_torque(alone, cycle, free))
    neither = MosaicController(outside_margin_nats=1e6, turn_margin_nats=None).fit(modules)
    assert not any(s.outside for s in _replay_with_torque(neither, cycle, free))
    # the same cycle with its own torque is inside, its shortfall well below the margin
    own = _replay_with_torque(ctl, cycle, cycle[:, 1])
    assert not any(s.outside for s in own) and ctl.turn_shortfall_nats < 10.0


def test_turn_statistic_is_the_mean_shortfall_of_the_best_module(
        modules: list[Module], held_out: list[list[np.ndarray]]) -> None:
    cycle = held_out[1][1]
    ctl = MosaicController(turn_margin_nats=None).fit(modules)
    _run(ctl, cycle)
    rows = forward_rows(cycle, increments=True)[:-1]
    tll = np.stack([torque_log_likelihood(m.forward, rows) for m in modules], axis=1)
    floors = np.array([np.quantile(m.torque_train_ll, 0.001) for m in modules])
    np.testing.assert_allclose(ctl.turn_floors_, floors)
    np.testing.assert_allclose(ctl.turn_shortfall_nats, np.mean((floors - tll).min(axis=1)),
                               rtol=1e-9)


def test_a_module_saved_with_the_forward_model_on_s_t_still_runs(
        modules: list[Module], held_out: list[list[np.ndarray]]) -> None:
    # Model folders written before the forward model moved to Δs_t: no forward_increments,
    # no torque_train_ll; the controller reads η_t in their layout and skips the turn test.
    cs = _clusters(0, (1,))[2]
    X = np.vstack([forward_rows(c) for c in cs])
    forward = GMM(6, input_dims=(1, 2, 3), random_state=0).fit(X)
    arrays = Module("old", forward, modules[2].inverse, None, None,
                    forward.log_likelihood(X)).to_arrays("m0.")
    del arrays["m0.forward_increments"], arrays["m0.torque_train_ll"]
    old = Module.from_arrays(arrays, "m0.")
    assert not old.forward_increments and len(old.torque_train_ll) == 0
    ctl = MosaicController(rf_cutoff_hz=None).fit([old, modules[1]])
    assert np.isnan(ctl.turn_floors_[0]) and np.isfinite(ctl.turn_floors_[1])
    cycle = held_out[2][3]
    steps = _run(ctl, cycle)
    np.testing.assert_allclose([s.log_likelihoods[0] for s in steps],
                               forward.log_likelihood(forward_rows(cycle)[:-1]), atol=1e-9)
    np.testing.assert_allclose([s.log_likelihoods[1] for s in steps],
                               task_log_likelihood(modules[1].forward,
                                                   modules[1].forward_rows(cycle)[:-1]),
                               atol=1e-9)
