"""GMM fitting, GMR and likelihoods (learning/gmm.py), checked against the gmr package."""

from __future__ import annotations

from pathlib import Path

import gmr
import numpy as np
import pytest

from learning.errors import NotFittedError, ParameterError
from learning.gmm import GMM
from learning.model_selection import Selection, select_n_components
from learning.mosaic import forward_rows, inverse_rows
from services.sim.bottle.demonstration import make_bottle_demonstration


def _cycle(setup: str, trial: int, index: int, seed: int = 0) -> np.ndarray:
    return make_bottle_demonstration(setup, trial, seed).cycle_signals(index)


@pytest.fixture(scope="module")
def cycles() -> list[np.ndarray]:
    return [_cycle(s, trial, k) for s in ("b3c2", "b1c3") for trial in (1, 2) for k in (1, 2)]


@pytest.fixture(scope="module")
def inverse_model(cycles: list[np.ndarray]) -> GMM:
    X = np.vstack([inverse_rows(c) for c in cycles])
    return GMM(8, input_dims=(0, 1, 2, 3), random_state=0).fit(X)


def _as_gmr(model: GMM) -> gmr.GMM:
    priors, means, covs = model.physical_parameters()
    return gmr.GMM(len(priors), priors=priors, means=means, covariances=covs)


def test_density_matches_gmr_in_physical_units(cycles: list[np.ndarray]) -> None:
    X = np.vstack([forward_rows(c) for c in cycles])
    model = GMM(6, random_state=0).fit(X)
    held_out = forward_rows(_cycle("b3c2", 3, 1))
    for Q in (X[::7], held_out):
        ref = np.log(_as_gmr(model).to_probability_density(Q))
        ok = np.isfinite(ref)  # gmr's linear density underflows far out; ours does not
        assert ok.mean() > 0.9
        np.testing.assert_allclose(model.log_likelihood(Q)[ok], ref[ok], rtol=0, atol=1e-10)


def test_gmr_prediction_matches_gmr_single_and_batch(inverse_model: GMM) -> None:
    queries = inverse_rows(_cycle("b3c2", 3, 2))[:, :4]
    ref = _as_gmr(inverse_model).predict([0, 1, 2, 3], queries)
    np.testing.assert_allclose(inverse_model.predict(queries), ref, rtol=0, atol=1e-10)
    for q, r in zip(queries[::15], ref[::15], strict=True):
        one = inverse_model.predict(q)
        assert one.shape == (2,)
        np.testing.assert_allclose(one, r, rtol=0, atol=1e-10)


def test_conditional_covariance_is_eq_3_9_over_gmr_components(inverse_model: GMM) -> None:
    q = inverse_rows(_cycle("b1c3", 3, 2))[60, :4]
    cond = _as_gmr(inverse_model).condition([0, 1, 2, 3], q)
    mean, cov = inverse_model.predict(q, return_cov=True)
    np.testing.assert_allclose(mean, cond.priors @ cond.means, rtol=0, atol=1e-10)
    expected = np.einsum("k,kab->ab", cond.priors**2, cond.covariances)
    np.testing.assert_allclose(cov, expected, rtol=1e-9, atol=1e-14)
    _, batch_cov = inverse_model.predict(q[None], return_cov=True)
    np.testing.assert_allclose(batch_cov[0], cov, rtol=1e-12)


def test_normalisation_jacobian_makes_densities_physical(cycles: list[np.ndarray]) -> None:
    X = np.vstack([forward_rows(c) for c in cycles])
    a = GMM(4, random_state=0).fit(X)
    b = GMM(4, random_state=0).fit(X * 1000.0)  # the same z-scores, so the same EM run
    np.testing.assert_allclose(b.log_likelihood(X * 1000.0),
                               a.log_likelihood(X) - 4 * np.log(1000.0), rtol=0, atol=1e-8)


def test_arrays_round_trip_through_npz_without_pickle(inverse_model: GMM,
                                                      tmp_path: Path) -> None:
    path = tmp_path / "gmm.npz"
    np.savez(path, **inverse_model.to_arrays())
    with np.load(path, allow_pickle=False) as z:
        back = GMM.from_arrays(dict(z))
    X = inverse_rows(_cycle("b3c2", 3, 1))
    np.testing.assert_array_equal(back.log_likelihood(X), inverse_model.log_likelihood(X))
    np.testing.assert_array_equal(back.predict(X[:, :4]), inverse_model.predict(X[:, :4]))
    assert back.n_components == 8 and back.reg_covar == inverse_model.reg_covar
    assert back.converged_ == inverse_model.converged_


def test_missing_array_is_named() -> None:
    with pytest.raises(ValueError, match="missing covariances"):
        GMM.from_arrays({"weights": np.ones(1), "means": np.zeros((1, 2)),
                         "data_mean": np.zeros(2), "data_scale": np.ones(2),
                         "input_dims": np.zeros(0, dtype=int)})


def test_bic_picks_more_components_for_multimodal_data_than_for_one_gaussian() -> None:
    rng = np.random.default_rng(0)
    one = rng.normal(size=(600, 2))
    centres = np.array([[0, 0], [8, 0], [0, 8], [8, 8], [4, 16]], dtype=float)
    five = centres[rng.integers(0, 5, 600)] + rng.normal(scale=0.5, size=(600, 2))
    cands = (1, 2, 3, 4, 5, 6, 8)
    sel_one = select_n_components(one, cands)
    sel_five = select_n_components(five, cands)
    assert sel_one.n_components == 1
    assert sel_five.n_components >= 4
    assert sel_five.n_components > sel_one.n_components
    assert sel_five.cv_agrees  # held-out likelihood also favours the BIC choice


def test_selection_returns_both_curves_and_subsamples_rows_with_groups() -> None:
    rng = np.random.default_rng(1)
    X = rng.normal(size=(1000, 3))
    groups = np.repeat(np.arange(10), 100)
    sel = select_n_components(X, (1, 2, 3), groups=groups, max_rows=300)
    assert isinstance(sel, Selection)
    assert sel.stride == 4 and sel.n_rows == 250 and sel.grouped and sel.n_folds == 5
    assert sel.bic.shape == sel.cv_mean.shape == sel.cv_se.shape == (3,)
    assert np.isfinite(sel.bic).all() and np.isfinite(sel.cv_mean).all()
    assert sel.cv_best in (1, 2, 3) and isinstance(sel.cv_agrees, bool)
    back = Selection.from_arrays(sel.to_arrays())
    assert back.n_components == sel.n_components and back.stride == 4
    np.testing.assert_array_equal(back.bic, sel.bic)


def test_bic_alone_chooses_as_with_cross_validation() -> None:
    rng = np.random.default_rng(3)
    centres = np.array([[0, 0], [8, 0], [0, 8], [8, 8]], dtype=float)
    X = centres[rng.integers(0, 4, 800)] + rng.normal(scale=0.5, size=(800, 2))
    groups = np.repeat(np.arange(8), 100)
    with_cv = select_n_components(X, (1, 2, 3, 4, 6), groups=groups)
    bic_only = select_n_components(X, (1, 2, 3, 4, 6), groups=groups, cross_validate=False)
    assert bic_only.n_components == with_cv.n_components
    np.testing.assert_array_equal(bic_only.bic, with_cv.bic)
    assert bic_only.n_folds == 0 and np.isnan(bic_only.cv_mean).all()
    assert with_cv.n_folds == 5 and np.isfinite(with_cv.cv_mean).all()


def test_few_groups_are_left_out_one_at_a_time() -> None:
    X = np.random.default_rng(2).normal(size=(300, 2))
    sel = select_n_components(X, (1, 2), groups=np.repeat([0, 1, 2], 100))
    assert sel.grouped and sel.n_folds == 3


def test_unfitted_model_raises_not_fitted() -> None:
    with pytest.raises(NotFittedError, match="not fitted"):
        GMM(3).log_likelihood(np.zeros((1, 2)))
    with pytest.raises(NotFittedError):
        GMM(3, input_dims=(0,)).predict(np.zeros(1))
    with pytest.raises(NotFittedError):
        GMM(3).to_arrays()


def test_bad_rows_raise_value_error_naming_what_was_wrong(inverse_model: GMM) -> None:
    X = np.random.default_rng(3).normal(size=(50, 3))
    X[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"X: 1 row\(s\) with NaN.*row 7"):
        GMM(2).fit(X)
    with pytest.raises(ValueError, match="X: expected a 2-D array"):
        GMM(2).fit(np.zeros(10))
    with pytest.raises(ValueError, match="X: expected 6 columns, found 4"):
        inverse_model.log_likelihood(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="x_in: expected 4 columns, found 3"):
        inverse_model.predict(np.zeros(3))
    with pytest.raises(ValueError, match="x_in: 1 row"):
        inverse_model.predict(np.array([0.0, np.inf, 0.0, 0.0]))
    with pytest.raises(ParameterError, match="n_components: .* 3 rows and cannot fit 5 "
                                             "components; use n_components ≤ 3"):
        GMM(5).fit(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="no input_dims"):
        GMM(1).fit(np.random.default_rng(0).normal(size=(20, 2))).predict(np.zeros(1))


def test_bad_hyperparameters_raise_value_error() -> None:
    X = np.random.default_rng(4).normal(size=(30, 2))
    with pytest.raises(ParameterError, match=r"n_components must be an int in \[1, inf\), "
                                             "got 2.5"):
        GMM(2.5).fit(X)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"reg_covar must be a number in \(0, inf\), "
                                             "got 0.0"):
        GMM(2, reg_covar=0.0).fit(X)
    with pytest.raises(ParameterError, match="tol must be a number in .*, got nan"):
        GMM(2, tol=float("nan")).fit(X)
    with pytest.raises(ValueError, match="input_dims"):
        GMM(2, input_dims=(0, 1)).fit(X)
