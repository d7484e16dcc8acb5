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


def test_step_is_eq_4_4_and_4_5_over_the_modules_gmms(modules: list[Module],
                                                      held_out: list[list[np.ndarray]]) -> None:
    cycle = held_out[1][0]
    steps = _run(MosaicController(rf_cutoff_hz=None).fit(modules), cycle)
    ll = np.stack([m.forward.log_likelihood(forward_rows(cycle)[:-1]) for m in modules], axis=1)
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
        assert lam.mean(axis=0).argmax() == 2 and lam.mean(axis=0)[2] > 0.6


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
        for t in range(1, 40):
            s_t, s_prev = cycle[t, 0], cycle[t - 1, 0]
            a_prev = cycle[t - 1, 1:] * (10.0 if 20 <= t < 23 else 1.0)  # three bad ticks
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
    ctl = MosaicController(rf_cutoff_hz=3.0, outside_margin_nats=50.0).fit(modules)
    path = tmp_path / "arrays.npz"
    np.savez(path, **ctl.to_arrays())
    with np.load(path, allow_pickle=False) as z:
        back = MosaicController.from_arrays(dict(z))
    assert back.names_ == ("cluster_1", "cluster_2", "cluster_3")
    assert back.rf_cutoff_hz == 3.0 and back.outside_margin_nats == 50.0
    np.testing.assert_array_equal(back.floors_, ctl.floors_)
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
