"""Grasp model (thesis §3.2): rotations, membership, projection, GMR, batch, arrays."""

from __future__ import annotations

import numpy as np
import pytest
from gmr import GMM as ReferenceGMM

from learning.errors import ParameterError
from learning.grasp import GraspModel, pose_to_q
from learning.rotations import (
    matrix_to_quat,
    o6_to_matrix,
    quat_to_matrix,
    quat_to_o6,
    quat_to_o6_one,
)


def cylinder_grasps(n: int = 600, seed: int = 0) -> np.ndarray:
    """Hands on a circle around a cylinder's axis, palm (hand z) towards the axis, hand y
    along the axis; θ (spread and three flexions) a smooth function of the position."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-0.05, 0.05, n)
    radius = 0.09 + 0.005 * rng.normal(size=n)
    h = np.c_[radius * np.cos(phi), radius * np.sin(phi), z]
    z_axis = np.c_[-np.cos(phi), -np.sin(phi), np.zeros(n)]
    y_axis = np.tile([0.0, 0.0, 1.0], (n, 1))
    x_axis = np.cross(y_axis, z_axis)
    hand = np.stack([x_axis, y_axis, z_axis], axis=-1)
    hand = small_rotations(rng, n, 0.1) @ hand  # ~6° of wrist slack about the ideal
    theta = np.c_[0.3 + 0.2 * np.sin(phi), 1.0 + 3 * z, 1.0 - 3 * z, 0.8 + 0.1 * np.cos(phi)]
    theta += 0.01 * rng.normal(size=theta.shape)
    return np.c_[h, hand[:, :, 0], hand[:, :, 1], theta]


def small_rotations(rng: np.random.Generator, n: int, scale_rad: float) -> np.ndarray:
    """Rotations (n, 3, 3) with axis–angle vectors ~ N(0, scale²)."""
    v = scale_rad * rng.normal(size=(n, 3))
    angle = np.linalg.norm(v, axis=1)
    half = angle / 2
    axis = v / np.maximum(angle, 1e-12)[:, None]
    return quat_to_matrix(np.c_[np.cos(half), np.sin(half)[:, None] * axis])


def random_queries(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return pose_to_q(rng.normal(scale=0.2, size=(n, 3)), rng.normal(size=(n, 4)))


@pytest.fixture(scope="module")
def model() -> GraspModel:
    return GraspModel(12, random_state=0).fit(cylinder_grasps())


# ---------------------------------------------------------------------- rotations


def test_o6_round_trip_recovers_rotation_and_canonical_quaternion() -> None:
    rng = np.random.default_rng(1)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    r = o6_to_matrix(quat_to_o6(q))
    np.testing.assert_allclose(r, quat_to_matrix(q), atol=1e-12)
    back = matrix_to_quat(r)
    np.testing.assert_allclose(back, q * np.sign(q[:, :1]), atol=1e-12)
    assert np.allclose(np.einsum("nij,nik->njk", r, r), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(r), 1.0)


def test_o6_of_one_quaternion_in_floats_is_the_array_version() -> None:
    q = np.random.default_rng(4).normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose([quat_to_o6_one(*r) for r in q.tolist()], quat_to_o6(q),
                               atol=1e-15)


def test_o6_is_the_same_for_q_and_minus_q() -> None:
    q = np.array([0.3, -0.5, 0.7, 0.2])
    np.testing.assert_allclose(quat_to_o6(q), quat_to_o6(-q), atol=1e-15)


def test_o6_changes_smoothly_through_half_turn_where_quaternion_sign_flips() -> None:
    angles = np.linspace(0, 2 * np.pi, 721)  # 0.5° steps through π
    axis = np.array([1.0, 2.0, -1.0]) / np.sqrt(6)
    quats = np.c_[np.cos(angles / 2), np.sin(angles / 2)[:, None] * axis]
    canonical = matrix_to_quat(quat_to_matrix(quats))
    o6 = quat_to_o6(canonical)
    step = np.radians(0.5)
    assert np.linalg.norm(np.diff(o6, axis=0), axis=1).max() < 2 * step
    # The canonical (w ≥ 0) quaternion jumps at π: the discontinuity o6 avoids.
    assert np.linalg.norm(np.diff(canonical, axis=0), axis=1).max() > 1.0


def test_gram_schmidt_orthonormalises_a_perturbed_o6() -> None:
    o6 = quat_to_o6(np.array([0.9, 0.1, 0.3, -0.2])) + np.array([0.1, 0, 0.05, 0, -0.1, 0.02])
    r = o6_to_matrix(o6)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r[:, 0], o6[:3] / np.linalg.norm(o6[:3]))


def test_degenerate_o6_and_zero_quaternion_refused() -> None:
    with pytest.raises(ValueError, match="degenerate"):
        o6_to_matrix(np.array([1.0, 0, 0, 2.0, 0, 0]))
    with pytest.raises(ValueError, match="non-zero"):
        quat_to_o6(np.zeros(4))


# ---------------------------------------------------------------------- fitting


def test_fit_refuses_quaternions_in_the_o6_columns() -> None:
    X = cylinder_grasps(100)
    X[5, 3:9] = [0.5, 0.5, 0.5, 0.5, 0.0, 0.0]
    with pytest.raises(ValueError, match="row 5"):
        GraspModel(2).fit(X)


def test_fit_chooses_components_by_bic_when_not_given() -> None:
    m = GraspModel(candidates=(1, 2, 4, 8), random_state=0).fit(cylinder_grasps(400))
    assert m.selection_ is not None
    assert m.n_components_ == m.selection_.n_components
    assert m.n_components_ > 1  # a ring is not one Gaussian
    assert m.n_theta_ == 4


# ---------------------------------------------------------------------- membership, plan


def test_membership_is_sum_of_unnormalised_gaussians(model: GraspModel) -> None:
    Q = random_queries(20, 3)
    d = model.mahalanobis(Q)
    np.testing.assert_allclose(model.membership(Q), np.exp(-0.5 * d**2).sum(axis=1))
    # Against a direct computation from the physical covariances.
    _, mu, cov = model.gmm_.physical_parameters()
    diff = Q[0] - mu[:, :9]
    d_direct = np.sqrt(np.einsum("ki,kij,kj->k", diff, np.linalg.inv(cov[:, :9, :9]), diff))
    np.testing.assert_allclose(d[0], d_direct, rtol=1e-8)
    # A component mean is a member: distance 0 to itself, membership ≥ 1.
    assert model.belongs(mu[0, :9]) and model.membership(mu[0, :9]) >= 1.0


def test_projection_lands_on_one_sigma_boundary_of_nearest_component(model: GraspModel) -> None:
    Q = random_queries(200, 4)
    d = model.mahalanobis(Q)
    assert (d.min(axis=1) > 1).all()  # far-away queries: all must be projected
    plans = model.plan_batch(Q)
    assert plans.projected.all()
    np.testing.assert_array_equal(plans.component, d.argmin(axis=1))
    d_star = model.mahalanobis(plans.q)[np.arange(len(Q)), plans.component]
    np.testing.assert_allclose(d_star, 1.0, atol=1e-9)
    # q* lies on the segment from q to the component's mean (Eq. 3.15, α ∈ (−1, 0)).
    _, mu, _ = model.gmm_.physical_parameters()
    mu_k = mu[plans.component, :9]
    t = np.einsum("ni,ni->n", plans.q - Q, mu_k - Q) / np.einsum("ni,ni->n", mu_k - Q, mu_k - Q)
    np.testing.assert_allclose(plans.q, Q + t[:, None] * (mu_k - Q), atol=1e-12)
    assert ((t > 0) & (t < 1)).all()


def test_sigma_two_projects_onto_two_sigma_boundary() -> None:
    m = GraspModel(6, sigma=2.0, random_state=0).fit(cylinder_grasps(300))
    p = m.plan(random_queries(1, 9)[0])
    assert p.projected
    assert m.mahalanobis(p.q)[p.component] == pytest.approx(2.0, abs=1e-9)


def member_queries(model: GraspModel, n: int, seed: int) -> np.ndarray:
    """Points 0.5 σ from component means. In 9-D, d² of a component's own data is χ²₉
    (median ≈ 2.9 σ), so almost no training grasp is a 1-σ member: the thesis' cut-off
    projects nearly every query."""
    rng = np.random.default_rng(seed)
    _, mu, cov = model.gmm_.physical_parameters()
    k = rng.integers(0, len(mu), n)
    u = rng.normal(size=(n, 9))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    chol = np.linalg.cholesky(cov[k][:, :9, :9])
    return mu[k, :9] + 0.5 * np.einsum("nij,nj->ni", chol, u)


def test_member_query_is_returned_unchanged(model: GraspModel) -> None:
    q = member_queries(model, 1, 7)[0]
    assert model.mahalanobis(q).min() <= 0.5 + 1e-9
    p = model.plan(q)
    assert not p.projected
    np.testing.assert_array_equal(p.q, q)
    np.testing.assert_allclose(p.position, q[:3])
    np.testing.assert_allclose(quat_to_matrix(p.quaternion_wxyz), o6_to_matrix(q[3:]),
                               atol=1e-12)


def test_gmr_theta_equals_reference_gmr(model: GraspModel) -> None:
    w, mu, cov = model.gmm_.physical_parameters()
    ref = ReferenceGMM(len(w), priors=w, means=mu, covariances=cov)
    plans = model.plan_batch(random_queries(50, 5))
    expected = ref.predict(np.arange(9), plans.q)
    np.testing.assert_allclose(plans.theta, expected, atol=1e-10)
    one = model.plan(random_queries(1, 6)[0])
    np.testing.assert_allclose(one.theta, ref.predict(np.arange(9), one.q[None])[0],
                               atol=1e-10)


def test_planned_theta_follows_the_training_function(model: GraspModel) -> None:
    # A hand on the ring at φ = π/2, z = 0: spread ≈ 0.3 + 0.2 sin φ = 0.5.
    hand = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # columns x, y, z of the hand
    q = pose_to_q([0.0, 0.09, 0.0], matrix_to_quat(hand))
    p = model.plan(q)
    assert p.theta[0] == pytest.approx(0.5, abs=0.05)


def test_batch_equals_single(model: GraspModel) -> None:
    Q = np.r_[random_queries(30, 8), member_queries(model, 30, 9)]
    plans = model.plan_batch(Q)
    assert len(plans) == len(Q) and plans.projected.any() and not plans.projected.all()
    for i, q in enumerate(Q):
        one, row = model.plan(q), plans[i]
        np.testing.assert_allclose(one.q, row.q, atol=1e-13)
        np.testing.assert_allclose(one.theta, row.theta, atol=1e-12)
        np.testing.assert_allclose(one.quaternion_wxyz, row.quaternion_wxyz, atol=1e-12)
        assert (one.component, one.projected) == (row.component, row.projected)
        assert one.membership == pytest.approx(row.membership, rel=1e-12)


def test_euclidean_metric_picks_nearest_projected_point_in_normalised_units() -> None:
    m = GraspModel(8, metric="euclidean", random_state=0).fit(cylinder_grasps(300))
    Q = random_queries(40, 10)
    plans = m.plan_batch(Q)
    scale = m.gmm_.data_scale_[:9]
    _, mu, _ = m.gmm_.physical_parameters()
    d = m.mahalanobis(Q)
    proj = mu[None, :, :9] + (1 / d)[..., None] * (Q[:, None] - mu[None, :, :9])
    dist = np.linalg.norm((proj - Q[:, None]) / scale, axis=2)
    np.testing.assert_array_equal(plans.component, dist.argmin(axis=1))


def test_arrays_round_trip_plans_the_same(model: GraspModel, tmp_path) -> None:
    path = tmp_path / "grasp.npz"
    np.savez(path, **model.to_arrays())
    with np.load(path, allow_pickle=False) as f:
        back = GraspModel.from_arrays(dict(f))
    Q = random_queries(20, 11)
    np.testing.assert_allclose(back.plan_batch(Q).q, model.plan_batch(Q).q, atol=1e-13)
    np.testing.assert_allclose(back.plan_batch(Q).theta, model.plan_batch(Q).theta, atol=1e-12)


def test_bad_query_shape_and_nan_refused(model: GraspModel) -> None:
    with pytest.raises(ValueError, match="pose_to_q"):
        model.plan(np.zeros(7))
    q = random_queries(1, 12)[0]
    q[4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        model.plan(q)


def test_more_components_than_grasps_is_a_parameter_error_naming_n_components() -> None:
    X = cylinder_grasps(250)
    with pytest.raises(ParameterError, match="n_components: X has 250 rows and cannot fit "
                                             "5000 components; use n_components ≤ 250"):
        GraspModel(5000).fit(X)
    with pytest.raises(ParameterError, match=r"sigma must be a number in \(0, inf\), got nan"):
        GraspModel(2, sigma=float("nan")).fit(X)
    with pytest.raises(ParameterError, match="metric must be one of 'euclidean', "
                                             "'mahalanobis', got 'cosine'"):
        GraspModel(2, metric="cosine").fit(X)


def test_boundary_points_lie_on_each_components_sigma_boundary(model: GraspModel) -> None:
    m = GraspModel(model.n_components_, sigma=0.5, random_state=0).fit(cylinder_grasps())
    q = m.boundary_points(7, np.random.default_rng(3))
    assert q.shape == (7 * m.n_components_, 9)
    d = m.mahalanobis(q).reshape(m.n_components_, 7, m.n_components_)
    for k in range(m.n_components_):  # component by component, at 0.5 σ of their own
        np.testing.assert_allclose(d[k, :, k], 0.5, rtol=1e-9)


def test_a_pruned_model_plans_only_with_the_kept_components(model: GraspModel) -> None:
    keep = np.zeros(model.n_components_, dtype=bool)
    keep[[0, 2]] = True
    small = model.pruned(keep)
    assert small.n_components_ == 2 and small.sigma == model.sigma
    np.testing.assert_allclose(small.gmm_.weights_.sum(), 1.0)
    Q = random_queries(50, 4)
    np.testing.assert_allclose(small.mahalanobis(Q), model.mahalanobis(Q)[:, keep], rtol=1e-9)
    plans = small.plan_batch(Q)
    assert set(plans.component.tolist()) <= {0, 1}
    with pytest.raises(ParameterError, match="keep"):
        model.pruned(np.zeros(model.n_components_, dtype=bool))
