"""The mimesis model on synthetic motions from known left-to-right HMMs (fixed seeds)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import norm

from learning.errors import ParameterError, PbdlabError
from learning.generation import generate, generate_frames
from learning.hmm import LeftToRightHMM, MimesisError, MimesisWarning
from learning.hmm_distance import bhattacharyya_gaussian, distance_matrix, hmm_distance
from learning.mixing import MimesisExtrapolationWarning, mix
from learning.model_selection import select_n_states
from learning.protosymbols import ProtoSymbolSpace, classical_mds

N_STATES, N_FEATURES = 5, 4
LABELS = ("small", "big", "low", "high")


def _truth(seed: int, spread: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """State means (N, D) that wander away from each other, and full covariances."""
    rng = np.random.default_rng(seed)
    means = np.cumsum(rng.normal(size=(N_STATES, N_FEATURES)) * spread, axis=0)
    a = rng.normal(size=(N_STATES, N_FEATURES, N_FEATURES)) * 0.3
    return means, a @ a.transpose(0, 2, 1) + 0.05 * np.eye(N_FEATURES)


def _demo(means: np.ndarray, covs: np.ndarray, rng: np.random.Generator,
          frames_per_state: float = 20.0) -> np.ndarray:
    """One demonstration: the state sequence in order, each state held for a duration that
    varies with the demonstrator's speed (×0.7–1.4) and per state (×0.8–1.25)."""
    n, d = means.shape
    scale = frames_per_state * rng.uniform(0.7, 1.4) * rng.uniform(0.8, 1.25, size=n)
    states = np.repeat(np.arange(n), np.maximum(1, np.round(scale)).astype(int))
    chol = np.linalg.cholesky(covs)
    return means[states] + np.einsum("tij,tj->ti", chol[states],
                                     rng.normal(size=(len(states), d)))


def _banded(a_ii: list[float]) -> np.ndarray:
    n = len(a_ii)
    a = np.diag(a_ii)
    a[np.arange(n - 1), np.arange(1, n)] = 1.0 - np.asarray(a_ii[:-1])
    return a


def _simple(means: np.ndarray, a_ii: list[float], var: float = 0.1,
            last: float | None = None) -> LeftToRightHMM:
    n, d = means.shape
    return LeftToRightHMM.from_parameters(means, np.tile(var * np.eye(d), (n, 1, 1)),
                                          _banded(a_ii), last_state_frames=last)


@pytest.fixture(scope="module")
def truth_and_demos() -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    means, covs = _truth(0)
    rng = np.random.default_rng(1)
    return means, covs, [_demo(means, covs, rng) for _ in range(12)]


@pytest.fixture(scope="module")
def fitted(truth_and_demos) -> LeftToRightHMM:
    return LeftToRightHMM(n_states=N_STATES).fit(truth_and_demos[2])


@pytest.fixture(scope="module")
def primitives() -> dict[str, tuple[list[LeftToRightHMM], list[np.ndarray]]]:
    """Four primitives around one shared shape; per label 8 training demonstrations and 2
    held-out ones."""
    base, _ = _truth(1)
    out = {}
    for k, label in enumerate(LABELS):
        rng = np.random.default_rng(10 + k)
        means = base + rng.normal(size=base.shape)
        covs = _truth(20 + k)[1]
        demos = [_demo(means, covs, rng) for _ in range(10)]
        out[label] = ([LeftToRightHMM(n_states=N_STATES).fit(demos[:8])], demos[8:])
    return out


@pytest.fixture(scope="module")
def space(primitives) -> ProtoSymbolSpace:
    return ProtoSymbolSpace().fit([primitives[k][0][0] for k in LABELS], list(LABELS))


# ---------------------------------------------------------------------- fitting


def test_fit_keeps_the_left_to_right_zeros_exactly(fitted):
    a = fitted.transmat_
    band = np.eye(N_STATES, dtype=bool) | np.eye(N_STATES, k=1, dtype=bool)
    assert np.all(a[~band] == 0.0)
    assert np.all(np.diagonal(a, 1) > 0)
    assert a[-1, -1] == 1.0
    np.testing.assert_allclose(a.sum(axis=1), 1.0)
    np.testing.assert_array_equal(fitted.startprob_, np.eye(N_STATES)[0])


def test_fit_recovers_the_generating_means_in_order(truth_and_demos, fitted):
    means, covs, _ = truth_and_demos
    np.testing.assert_allclose(fitted.means_, means, atol=0.25)
    assert fitted.covars_.shape == (N_STATES, N_FEATURES, N_FEATURES)
    np.testing.assert_allclose(fitted.covars_, covs, atol=0.15)
    assert fitted.n_features_ == N_FEATURES and fitted.converged_


def test_fit_learns_the_durations(truth_and_demos, fitted):
    demos = truth_and_demos[2]
    # The demonstrations hold each state for ~21 frames on average (20 × E[speed × jitter]).
    mean_frames = np.mean([len(d) for d in demos]) / N_STATES
    np.testing.assert_allclose(fitted.expected_durations(), mean_frames, rtol=0.25)
    assert fitted.last_state_frames_ == pytest.approx(fitted.state_frames_[-1])


def test_score_prefers_the_generating_model(truth_and_demos, fitted):
    means, covs, _ = truth_and_demos
    other = LeftToRightHMM.from_parameters(means[::-1], covs, fitted.transmat_)
    seq = _demo(means, covs, np.random.default_rng(99))
    assert fitted.score(seq) > other.score(seq) + 100


def test_diag_baseline_fits_diagonal_covariances(truth_and_demos):
    hmm = LeftToRightHMM(n_states=N_STATES, covariance_type="diag").fit(truth_and_demos[2])
    off = hmm.covars_ * (1 - np.eye(N_FEATURES))
    assert np.all(off == 0.0)
    np.testing.assert_allclose(hmm.means_, truth_and_demos[0], atol=0.4)


def test_never_visited_state_is_repaired_not_a_zero_row():
    # One demonstration with exactly one frame per state: the last state gets no posterior
    # mass and hmmlearn (#285) would leave it a zero transition row.
    seq = np.random.default_rng(5).normal(size=(6, 2))
    with pytest.warns(MimesisWarning, match="hmmlearn #285"):
        hmm = LeftToRightHMM(n_states=6).fit([seq])
    assert hmm.repaired_states_
    np.testing.assert_allclose(hmm.transmat_.sum(axis=1), 1.0)
    assert np.isfinite(hmm.means_).all() and np.isfinite(hmm.score(seq))


def test_fit_rejects_sequences_shorter_than_the_chain():
    with pytest.raises(MimesisError, match="expected at least 5 frames .* found 3"):
        LeftToRightHMM(n_states=5).fit([np.zeros((3, 2)), np.zeros((9, 2))])
    with pytest.raises(MimesisError, match="expected 2 features, found 3"):
        LeftToRightHMM(n_states=2).fit([np.zeros((9, 2)), np.zeros((9, 3))])


def test_from_parameters_rejects_a_transition_outside_the_band():
    a = _banded([0.5, 0.5, 1.0])
    a[0, 1], a[0, 2] = 0.25, 0.25
    with pytest.raises(MimesisError, match="left-to-right"):
        LeftToRightHMM.from_parameters(np.zeros((3, 2)), np.tile(np.eye(2), (3, 1, 1)), a)
    with pytest.raises(MimesisError, match=r"covars \(3, 2, 2\)"):
        LeftToRightHMM.from_parameters(np.zeros((3, 2)), np.eye(2), _banded([0.5, 0.5, 1.0]))


def test_arrays_round_trip(fitted):
    back = LeftToRightHMM.from_arrays(fitted.to_arrays())
    seq = np.asarray(fitted.means_[np.repeat(np.arange(N_STATES), 10)])
    assert back.score(seq) == pytest.approx(fitted.score(seq))
    np.testing.assert_array_equal(back.expected_durations(), fitted.expected_durations())


def test_select_n_states_picks_the_generating_count(truth_and_demos):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sel = select_n_states(truth_and_demos[2], candidates=(2, 5, 8), folds=3)
    assert sel.chosen == 5
    assert sel.cv_mean[0] < sel.cv_mean[1] - 5 * sel.cv_se[1]   # 2 states are clearly worse
    assert sel.n_folds == 3 and np.all(sel.cv_se > 0)


# ---------------------------------------------------------------------- distances


def test_bhattacharyya_of_identical_gaussians_is_zero():
    cov = np.array([[2.0, 0.3], [0.3, 0.5]])
    assert bhattacharyya_gaussian([1.0, -2.0], cov, [1.0, -2.0], cov) == pytest.approx(0.0,
                                                                                       abs=1e-12)


def test_bhattacharyya_matches_the_integral_in_1d():
    mu_p, var_p, mu_q, var_q = 0.3, 0.5, 1.7, 2.0
    integral, _ = quad(lambda x: np.sqrt(norm.pdf(x, mu_p, np.sqrt(var_p))
                                         * norm.pdf(x, mu_q, np.sqrt(var_q))), -30, 30)
    assert bhattacharyya_gaussian(mu_p, var_p, mu_q, var_q) == pytest.approx(-np.log(integral),
                                                                             rel=1e-8)


def test_bhattacharyya_is_symmetric():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 3, 3))
    cp, cq = a @ a.T + 0.1 * np.eye(3), b @ b.T + 0.1 * np.eye(3)
    mp, mq = rng.normal(size=(2, 3))
    d = bhattacharyya_gaussian(mp, cp, mq, cq)
    assert d > 0
    assert d == pytest.approx(bhattacharyya_gaussian(mq, cq, mp, cp), rel=1e-12)


def test_hmm_distance_to_itself_is_zero_and_sums_over_states(fitted):
    assert hmm_distance(fitted, fitted) == pytest.approx(0.0, abs=1e-9)
    # Identity covariances: BD = |Δμ|²/8 per state, so DB = Σ |Δμ_i| / √8.
    a = _simple(np.zeros((3, 2)), [0.5, 0.5, 1.0], var=1.0)
    b = _simple(np.array([[3.0, 4.0], [0.0, 1.0], [0.0, 0.0]]), [0.5, 0.5, 1.0], var=1.0)
    assert hmm_distance(a, b) == pytest.approx((5.0 + 1.0) / np.sqrt(8.0))


def test_distance_matrix_is_symmetric_with_a_zero_diagonal(space):
    hmms = space.hmms_
    dist = distance_matrix(hmms)
    np.testing.assert_array_equal(dist, dist.T)
    np.testing.assert_array_equal(np.diag(dist), 0.0)
    assert dist[0, 3] == pytest.approx(hmm_distance(hmms[3], hmms[0]))
    assert np.all(dist[~np.eye(4, dtype=bool)] > 1.0)


def test_hmm_distance_requires_the_same_shape():
    a = _simple(np.zeros((3, 2)), [0.5, 0.5, 1.0])
    b = _simple(np.zeros((2, 2)), [0.5, 1.0])
    with pytest.raises(MimesisError, match="same number of states and features"):
        hmm_distance(a, b)


# ---------------------------------------------------------------------- proto-symbol space


def test_classical_mds_reproduces_a_euclidean_matrix():
    pts = np.random.default_rng(4).normal(size=(6, 3))
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    emb, neg = classical_mds(dist, 3)
    np.testing.assert_allclose(np.linalg.norm(emb[:, None] - emb[None], axis=-1), dist,
                               atol=1e-9)
    assert neg == pytest.approx(0.0, abs=1e-9)


def test_space_of_euclidean_hmms_has_zero_stress():
    # One state, identity covariance: DB = |Δμ|/√8 is Euclidean, so MDS is exact.
    means = np.random.default_rng(6).normal(size=(6, 3)) * 3
    hmms = [_simple(m[None], [1.0], var=1.0) for m in means]
    space = ProtoSymbolSpace(n_dims=3).fit(hmms, [f"p{i}" for i in range(6)])
    expected = np.linalg.norm(means[:, None] - means[None], axis=-1) / np.sqrt(8.0)
    np.testing.assert_allclose(space.distances_, expected, rtol=1e-10)
    assert space.stress1_ < 1e-6 and space.classical_stress1_ < 1e-6
    assert space.negative_eigen_fraction_ == pytest.approx(0.0, abs=1e-9)
    # A training HMM is placed on its own proto-symbol.
    np.testing.assert_allclose(space.place(hmms[2]), space.points_[2], atol=1e-6)


def test_non_euclidean_matrix_reports_lost_eigenvalues_and_smacof_helps():
    rng = np.random.default_rng(7)
    hmms = []
    for _ in range(8):
        a = rng.normal(size=(3, 2, 2))
        covs = a @ a.transpose(0, 2, 1) + 0.05 * np.eye(2)
        hmms.append(LeftToRightHMM.from_parameters(rng.normal(size=(3, 2)), covs,
                                                   _banded([0.5, 0.5, 1.0])))
    space = ProtoSymbolSpace(n_dims=2).fit(hmms, [str(i) for i in range(8)])
    assert 0.0 < space.negative_eigen_fraction_ < 1.0
    assert space.stress_ < space.classical_stress_
    assert space.stress1_ == pytest.approx(
        np.sqrt(space.stress_ / (np.triu(space.distances_, 1) ** 2).sum()))
    plain = ProtoSymbolSpace(n_dims=2, refine=False).fit(hmms, [str(i) for i in range(8)])
    assert plain.stress_ == pytest.approx(space.classical_stress_)
    assert plain.n_iter_ == 0


def test_training_hmms_are_placed_on_their_own_proto_symbols(space):
    gap = min(np.linalg.norm(space.points_[i] - space.points_[j])
              for i in range(4) for j in range(i))
    for i, hmm in enumerate(space.hmms_):
        rec = space.recognize(hmm)
        assert rec.label == LABELS[i]
        assert rec.distances[i] < 0.05 * gap


def test_held_out_demonstrations_are_recognised(primitives, space):
    for label in LABELS:
        for demo in primitives[label][1]:
            rec = space.recognize(LeftToRightHMM(n_states=N_STATES).fit([demo]))
            assert rec.label == label
            assert rec.point.shape == (3,) and rec.distances.shape == (4,)


# ---------------------------------------------------------------------- interpolation


def test_space_arrays_round_trip_places_and_recognises_the_same(primitives, space):
    back = ProtoSymbolSpace.from_arrays(space.to_arrays())
    assert back.labels_ == space.labels_
    np.testing.assert_array_equal(back.points_, space.points_)
    assert back.stress_ == space.stress_ and back.n_iter_ == space.n_iter_
    held = LeftToRightHMM(n_states=N_STATES).fit(primitives["big"][1])
    np.testing.assert_allclose(back.place(held), space.place(held), rtol=1e-12)
    assert back.recognize(held).label == space.recognize(held).label


@pytest.mark.parametrize(("params", "message"), [
    ({"n_states": 0}, r"n_states must be an int in \[1, inf\), got 0"),
    ({"min_covar": float("nan")}, "min_covar must be a number in .*, got nan"),
    ({"covariance_type": "spherical"}, "covariance_type must be one of 'diag', 'full'"),
])
def test_bad_hyperparameters_name_the_parameter_and_value(truth_and_demos, params, message):
    with pytest.raises(ParameterError, match=message):
        LeftToRightHMM(**params).fit(truth_and_demos[2])
    with pytest.raises(ParameterError, match=r"n_dims must be an int in \[1, inf\), got 0"):
        ProtoSymbolSpace(n_dims=0).fit([], [])


def test_mix_with_one_coefficient_returns_that_hmm(primitives):
    a, b = primitives["small"][0][0], primitives["big"][0][0]
    m = mix([a, b], [1.0, 0.0])
    np.testing.assert_allclose(m.means_, a.means_)
    np.testing.assert_allclose(m.covars_, a.covars_)
    np.testing.assert_allclose(m.transmat_, a.transmat_, atol=1e-12)
    assert m.last_state_frames_ == pytest.approx(a.last_state_frames_)


def test_half_mix_averages_durations_and_means():
    a = _simple(np.zeros((3, 2)), [0.5, 0.8, 1.0], last=4.0)      # durations 2, 5, 4
    b = _simple(np.ones((3, 2)), [0.75, 0.9, 1.0], last=8.0)     # durations 4, 10, 8
    m = mix([a, b], [0.5, 0.5])
    np.testing.assert_allclose(m.expected_durations(), [3.0, 7.5, 6.0])   # Eq. 5.6
    np.testing.assert_allclose(np.diagonal(m.transmat_), [2 / 3, 6.5 / 7.5, 1.0])  # Eq. 5.7
    np.testing.assert_allclose(m.means_, 0.5)                            # Eq. 5.10
    np.testing.assert_allclose(m.covars_, 0.05 * np.eye(2)[None].repeat(3, 0))  # Eq. 5.11


@pytest.mark.parametrize(("coefficients", "message"), [
    ([0.6, 0.6], "sum of 1, found 1.2"),
    ([1.5, -0.5], "expected all ≥ 0"),
    ([1.0], "one coefficient per HMM"),
])
def test_mix_rejects_bad_coefficients(coefficients, message):
    a = _simple(np.zeros((3, 2)), [0.5, 0.8, 1.0])
    b = _simple(np.ones((3, 2)), [0.75, 0.9, 1.0])
    with pytest.raises(MimesisError, match=message) as err:
        mix([a, b], coefficients)
    assert isinstance(err.value, PbdlabError)


def test_mix_rejects_different_state_counts():
    a = _simple(np.zeros((3, 2)), [0.5, 0.8, 1.0])
    b = _simple(np.ones((2, 2)), [0.75, 1.0])
    with pytest.raises(MimesisError, match="same number of states"):
        mix([a, b], [0.5, 0.5])


def test_extrapolation_warns_that_feasibility_is_not_guaranteed():
    a = _simple(np.zeros((3, 2)), [0.75, 0.9, 1.0], last=8.0)
    b = _simple(np.ones((3, 2)), [0.5, 0.8, 1.0], last=4.0)
    with pytest.warns(MimesisExtrapolationWarning, match="feasibility"):
        m = mix([a, b], [1.5, -0.5], allow_extrapolation=True)
    np.testing.assert_allclose(m.means_, -0.5)
    np.testing.assert_allclose(m.expected_durations(), [1.5 * 4 - 0.5 * 2, 1.5 * 10 - 2.5,
                                                        1.5 * 8 - 2.0])


def test_infeasible_duration_violates_eq_5_8():
    a = _simple(np.zeros((3, 2)), [0.5, 0.8, 1.0])     # s_0 = 2
    b = _simple(np.ones((3, 2)), [0.8, 0.8, 1.0])      # s_0 = 5
    with pytest.warns(MimesisExtrapolationWarning):
        with pytest.raises(MimesisError, match=r"state 0: .* = -1 < 1 \(Eq. 5.8\)"):
            mix([a, b], [2.0, -1.0], allow_extrapolation=True)


# ---------------------------------------------------------------------- generation


def test_generate_follows_the_states_in_order_for_the_expected_length():
    means = np.arange(5)[:, None] * np.array([[4.0, -2.0]])
    hmm = _simple(means, [0.9, 0.9, 0.9, 0.9, 1.0], var=0.05, last=10.0)
    assert generate_frames(hmm) == pytest.approx(50.0)
    motion = generate(hmm, n_samples=200, random_state=0)
    assert motion.shape[1] == 2
    assert abs(len(motion) - 50) < 7        # mean of 200 sums of geometric durations
    np.testing.assert_allclose(motion[0], means[0], atol=0.1)
    np.testing.assert_allclose(motion[-1], means[-1], atol=0.1)
    closest = [int(np.argmin(np.linalg.norm(motion - m, axis=1))) for m in means]
    assert closest == sorted(closest) and len(set(closest)) == 5
    # Same seed, same motion.
    np.testing.assert_array_equal(generate(hmm, n_samples=200, random_state=0), motion)


def test_generate_from_a_fitted_hmm_starts_and_ends_like_the_demonstrations(truth_and_demos,
                                                                           fitted):
    means = truth_and_demos[0]
    motion = generate(fitted, n_samples=100, random_state=1)
    assert motion.shape[1] == N_FEATURES
    assert len(motion) == pytest.approx(generate_frames(fitted), rel=0.1)
    # Every sampled path starts in the first state and ends in the last; in between the
    # average blurs neighbouring states (geometric durations), so only the ends are pinned.
    np.testing.assert_allclose(motion[0], means[0], atol=0.3)
    np.testing.assert_allclose(motion[-1], means[-1], atol=0.3)
