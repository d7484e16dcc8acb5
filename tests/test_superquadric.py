"""Superquadrics, object sigmoids and compound grasp models (thesis §3.4)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from scipy.linalg import block_diag

from learning.compound_grasp import CompoundGraspModel
from learning.grasp import GraspModel, pose_to_q
from learning.rotations import o6_to_matrix, quat_to_matrix
from learning.superquadric import (
    SHAPES,
    Primitive,
    inside_outside,
    object_sigmoid,
    parse_compound,
)
from tests.test_grasp import cylinder_grasps, random_queries, small_rotations

ROT = quat_to_matrix(np.array([0.8, 0.2, -0.4, 0.3]))
CENTRE = np.array([0.1, -0.2, 0.3])


def unit_vectors(n: int, seed: int) -> np.ndarray:
    u = np.random.default_rng(seed).normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


# ---------------------------------------------------------------------- r and sigmoid


def test_sphere_r_is_one_on_surface_below_inside_above_outside() -> None:
    u = unit_vectors(200, 0)
    a, eps = [0.07] * 3, SHAPES["sphere"]
    for scale, expected in ((1.0, 1.0), (0.5, 0.25), (2.0, 4.0)):
        pts = CENTRE + (0.07 * scale * u) @ ROT.T
        np.testing.assert_allclose(inside_outside(pts, a, eps, CENTRE, ROT), expected,
                                   rtol=1e-12)


def test_box_like_r_on_faces_and_corners_with_negative_coordinates() -> None:
    a, eps = np.array([0.03, 0.05, 0.02]), SHAPES["box"]
    faces = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]) * a
    np.testing.assert_allclose(inside_outside(faces, a, eps), 1.0, rtol=1e-12)
    # Near-sharp corners: 90 % of the way to a corner is inside, 110 % outside.
    corners = np.array([[-1, 1, -1], [1, -1, 1]]) * a
    assert (inside_outside(0.9 * corners, a, eps) < 1).all()
    assert (inside_outside(1.1 * corners, a, eps) > 1).all()
    r_pos = inside_outside(np.abs(corners), a, eps)
    np.testing.assert_array_equal(inside_outside(corners, a, eps), r_pos)  # |x|, no NaN


def test_cylinder_shape_matches_eq_3_4() -> None:
    a, eps = np.array([0.04, 0.04, 0.075]), SHAPES["cylinder"]
    phi = np.linspace(0, 2 * np.pi, 50)
    side = np.c_[0.04 * np.cos(phi), 0.04 * np.sin(phi), np.zeros(50)]
    np.testing.assert_allclose(inside_outside(side, a, eps), 1.0, rtol=1e-12)
    x, y, z = 0.3, 0.5, 0.9  # Eq. 3.4 on unit axes: (x² + y²)¹⁰ + z²⁰
    np.testing.assert_allclose(inside_outside([x * 0.04, y * 0.04, z * 0.075], a, eps),
                               (x * x + y * y) ** 10 + z**20, rtol=1e-12)


def test_sigmoid_half_on_surface_and_safe_far_away() -> None:
    assert object_sigmoid(1.0) == 0.5
    assert object_sigmoid(0.0) < 1e-40 and object_sigmoid(1.2) > 1 - 1e-8
    prim = Primitive("sphere", [0.07] * 3, [1.0, 1.0], CENTRE, [0.8, 0.2, -0.4, 0.3])
    surface = CENTRE + (0.07 * unit_vectors(20, 1)) @ ROT.T
    np.testing.assert_allclose(prim.sigmoid(surface), 0.5, atol=1e-10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        far = inside_outside([[1e30, 0, 0]], [0.01] * 3, [0.05, 0.05])
        assert np.isinf(far).all() and object_sigmoid(far)[0] == 1.0


# ---------------------------------------------------------------------- JSON


def doc(**override: object) -> dict:
    base: dict = {"primitives": [
        {"name": "cylinder", "a": [0.04, 0.04, 0.075], "eps": [0.1, 1.0],
         "position": [0, 0, 0], "quaternion_wxyz": [1, 0, 0, 0]},
        {"name": "sphere", "a": [0.05, 0.05, 0.05], "eps": [1, 1],
         "position": [0.07, 0, 0], "quaternion_wxyz": [2, 0, 0, 0]},
    ]}
    base["primitives"][1].update(override)
    return base


def test_json_parses_and_normalises_quaternion() -> None:
    prims = parse_compound(json.dumps(doc()))
    assert [p.name for p in prims] == ["cylinder", "sphere"]
    np.testing.assert_allclose(prims[1].quaternion_wxyz, [1, 0, 0, 0])
    np.testing.assert_allclose(prims[1].position, [0.07, 0, 0])


@pytest.mark.parametrize(("override", "message"), [
    ({"a": [0.05, 0.05, -0.1]}, r"primitives\[1\]\.a\[2\]: expected a positive"),
    ({"eps": [0.0, 1.0]}, r"primitives\[1\]\.eps\[0\]: expected a positive"),
    ({"colour": "red"}, r"primitives\[1\]\.colour: unknown field"),
    ({"quaternion_wxyz": [1e-9, 0, 0, 0]}, r"primitives\[1\]\.quaternion_wxyz: norm"),
    ({"quaternion_wxyz": [1, 0, 0]}, r"primitives\[1\]\.quaternion_wxyz: expected a list of 4"),
    ({"position": [0, "x", 0]}, r"primitives\[1\]\.position\[1\]: expected a number"),
    ({"name": ""}, r"primitives\[1\]\.name"),
])
def test_json_errors_name_field_and_index(override: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_compound(json.dumps(doc(**override)))


def test_json_nan_refused() -> None:
    text = json.dumps(doc(position=[0, float("nan"), 0]))
    assert "NaN" in text
    with pytest.raises(ValueError, match=r"primitives\[1\]\.position\[1\]: expected a finite"):
        parse_compound(text)


def test_json_structure_errors() -> None:
    with pytest.raises(ValueError, match="not valid JSON"):
        parse_compound("{primitives")
    with pytest.raises(ValueError, match="objects: unknown field"):
        parse_compound({"primitives": doc()["primitives"], "objects": []})
    with pytest.raises(ValueError, match=r"primitives\[0\]\.a: missing"):
        parse_compound({"primitives": [{"name": "box", "eps": [0.1, 0.1]}]})
    with pytest.raises(ValueError, match="primitives: expected a non-empty list"):
        parse_compound({"primitives": []})


# ---------------------------------------------------------------------- compound model


def sphere_grasps(n: int = 500, radius: float = 0.08, seed: int = 1) -> np.ndarray:
    """Palm towards the centre of a sphere; θ smooth in the direction."""
    rng = np.random.default_rng(seed)
    u = unit_vectors(4 * n, seed)
    u = u[np.abs(u[:, 2]) < 0.8][:n]
    z_axis = -u
    x_axis = np.cross(u, [0.0, 0.0, 1.0])
    x_axis /= np.linalg.norm(x_axis, axis=1, keepdims=True)
    hand = small_rotations(rng, n, 0.1) @ np.stack([x_axis, np.cross(z_axis, x_axis),
                                                     z_axis], axis=-1)
    theta = np.c_[0.5 + 0.2 * u[:, 0], 1.2 + 0.3 * u[:, 2], 1.1 - 0.2 * u[:, 1],
                  np.full(n, 0.9)] + 0.01 * rng.normal(size=(n, 4))
    return np.c_[radius * u, hand[:, :, 0], hand[:, :, 1], theta]


@pytest.fixture(scope="module")
def models() -> dict[str, GraspModel]:
    return {"cylinder": GraspModel(10, random_state=0).fit(cylinder_grasps(500)),
            "sphere": GraspModel(8, random_state=0).fit(sphere_grasps())}


@pytest.fixture(scope="module")
def knob(models: dict[str, GraspModel]) -> CompoundGraspModel:
    """A cylinder with a sphere stuck on its side, overlapping both grasp rings."""
    return CompoundGraspModel().fit(parse_compound(doc()), models)


def test_placed_model_is_the_primitive_model_moved(models: dict[str, GraspModel]) -> None:
    quat = np.array([0.8, 0.2, -0.4, 0.3]) / np.linalg.norm([0.8, 0.2, -0.4, 0.3])
    prim = Primitive("cylinder", [0.04, 0.04, 0.075], SHAPES["cylinder"], CENTRE, quat)
    single = CompoundGraspModel().fit([prim], models)
    base = models["cylinder"]
    t_mat = block_diag(ROT, ROT, ROT, np.eye(4))
    shift = np.r_[CENTRE, np.zeros(10)]
    X = cylinder_grasps(50, seed=3)
    np.testing.assert_allclose(single.gmms_[0].log_likelihood(X @ t_mat.T + shift),
                               base.gmm_.log_likelihood(X), rtol=1e-9)
    # Mahalanobis and GMR are equivariant: planning in the moved frame is planning moved.
    Q = random_queries(40, 4)
    moved = single.plan_batch(Q @ t_mat[:9, :9].T + shift[:9])
    plans = base.plan_batch(Q)
    np.testing.assert_allclose(moved.q, plans.q @ t_mat[:9, :9].T + shift[:9], atol=1e-10)
    np.testing.assert_allclose(moved.theta, plans.theta, atol=1e-9)
    np.testing.assert_array_equal(moved.component, plans.component)
    assert moved.feasible.all() and (moved.l == 1.0).all()


def test_component_inside_other_primitive_is_infeasible(knob: CompoundGraspModel) -> None:
    sphere = knob.primitives_[1]
    mu = knob._qc.means
    inside = np.flatnonzero((knob.owner_ == 0) & (sphere.r(mu[:, :3]) < 0.8))
    assert len(inside), "the sphere should swallow part of the cylinder's grasp ring"
    k = int(inside[0])
    q = mu[k]  # the component's own mean: a member, q_k* = q, inside the sphere
    _, d, l_k = knob.projections(q[None])
    assert d[0, k] < 1e-9 and l_k[0, k] < 1e-6
    plan = knob.plan(q)
    assert plan.component != k and plan.feasible and plan.l > 0.5
    assert knob.primitives_[1 - plan.primitive].r(plan.position) > 1
    # The sphere's own components inside the cylinder are trimmed the same way.
    cyl = knob.primitives_[0]
    inside_cyl = np.flatnonzero((knob.owner_ == 1) & (cyl.r(mu[:, :3]) < 0.8))
    assert len(inside_cyl)
    assert knob.projections(mu[inside_cyl])[2][np.arange(len(inside_cyl)), inside_cyl].max() \
        < 1e-6


def test_planned_hand_is_never_inside_another_primitive(knob: CompoundGraspModel) -> None:
    plans = knob.plan_batch(random_queries(300, 5))
    assert plans.feasible.all()
    owner_other = 1 - plans.primitive
    r_other = np.array([knob.primitives_[j].r(h) for j, h in zip(owner_other, plans.position,
                                                                   strict=True)])
    assert (r_other > 1).all()
    d_star = knob.mahalanobis(plans.q)[np.arange(len(plans)), plans.component]
    assert np.all(d_star < 1 + 1e-9)


def test_density_is_sum_of_trimmed_primitive_densities(knob: CompoundGraspModel) -> None:
    X = np.r_[cylinder_grasps(20, seed=6), sphere_grasps(20, seed=7)]
    X[20:, :3] += knob.primitives_[1].position
    s_cyl = knob.primitives_[0].sigmoid(X[:, :3])
    s_sph = knob.primitives_[1].sigmoid(X[:, :3])
    p_cyl = np.exp(knob.gmms_[0].log_likelihood(X))
    p_sph = np.exp(knob.gmms_[1].log_likelihood(X))
    np.testing.assert_allclose(knob.density(X), p_cyl * s_sph + p_sph * s_cyl, rtol=1e-10)


def test_compound_batch_equals_single(knob: CompoundGraspModel) -> None:
    Q = np.r_[random_queries(20, 8), knob._qc.means[::3]]
    plans = knob.plan_batch(Q)
    np.testing.assert_allclose(plans.membership, knob.membership(Q), rtol=1e-12)
    for i, q in enumerate(Q):
        one, row = knob.plan(q), plans[i]
        np.testing.assert_allclose(one.q, row.q, atol=1e-13)
        np.testing.assert_allclose(one.theta, row.theta, atol=1e-12)
        np.testing.assert_allclose(one.quaternion_wxyz, row.quaternion_wxyz, atol=1e-12)
        assert (one.component, one.primitive, one.feasible) == \
            (row.component, row.primitive, row.feasible)


def test_missing_model_and_mismatched_fingers_refused(models: dict[str, GraspModel]) -> None:
    prims = parse_compound(doc(name="handle"))
    with pytest.raises(ValueError, match=r"primitives\[1\]\.name: no model named 'handle'"):
        CompoundGraspModel().fit(prims, models)
    three = GraspModel(3, random_state=0).fit(sphere_grasps(200)[:, :12])
    with pytest.raises(ValueError, match="same number of finger joints"):
        CompoundGraspModel().fit(parse_compound(doc()),
                                 {"cylinder": models["cylinder"], "sphere": three})


def test_pose_to_q_broadcasts_one_orientation() -> None:
    q = pose_to_q(np.zeros((5, 3)), [1, 0, 0, 0])
    assert q.shape == (5, 9)
    np.testing.assert_allclose(q[:, 3:], [[1, 0, 0, 0, 1, 0]] * 5)


def _hand_box() -> np.ndarray:
    """Corners of a 6 × 6 × 10 cm block behind and ahead of the palm, palm frame, m."""
    return np.array([[x, y, z] for x in (-0.03, 0.03) for y in (-0.03, 0.03)
                     for z in (-0.02, 0.08)])


def test_the_hand_test_keeps_every_hand_point_outside_the_other_primitives(
        models: dict[str, GraspModel], knob: CompoundGraspModel) -> None:
    hand = _hand_box()
    guarded = CompoundGraspModel(hand_points_m=hand, hand_candidates=40).fit(
        parse_compound(doc()), models)
    Q = random_queries(200, 9)
    plain, checked = knob.plan_batch(Q), guarded.plan_batch(Q)
    assert checked.feasible.mean() > 0.5

    def worst_other_r(plans: object) -> np.ndarray:
        out = []
        for q, owner in zip(plans.q, plans.primitive, strict=True):  # type: ignore[attr-defined]
            pts = q[:3] + hand @ o6_to_matrix(q[3:]).T
            out.append(knob.primitives_[1 - owner].r(pts).min())
        return np.array(out)

    r_checked = worst_other_r(checked)[checked.feasible]
    assert (r_checked > 1).all()  # every point of every found hand outside the neighbour
    assert (worst_other_r(plain) <= 1).any()  # the palm test alone lets some hands in
    # where the thesis' choice already clears the neighbour and its component survived the
    # trim, the hand test keeps it
    clear = (worst_other_r(plain) > 1) & guarded.kept_[plain.component]
    np.testing.assert_array_equal(checked.component[clear], plain.component[clear])
    with pytest.raises(ValueError, match="hand_points_m"):
        CompoundGraspModel(hand_points_m=np.zeros((3, 2))).fit(parse_compound(doc()), models)


def test_the_hand_trim_drops_the_components_whose_hand_reaches_a_neighbour(
        models: dict[str, GraspModel], knob: CompoundGraspModel) -> None:
    hand = _hand_box()
    trimmed = CompoundGraspModel(hand_points_m=hand).fit(parse_compound(doc()), models)
    means = trimmed._qc.means
    worst = np.array([trimmed.primitives_[1 - o].r(m[:3] + hand @ o6_to_matrix(m[3:]).T).min()
                      for m, o in zip(means, trimmed.owner_, strict=True)])
    assert trimmed.kept_.any() and not trimmed.kept_.all()
    assert (worst[trimmed.kept_] > 1).all()  # a kept component's mean hand clears the other
    assert not trimmed.kept_[worst < 1].any()  # a mean hand inside the other: dropped
    # planning never picks a trimmed component where a kept one is feasible
    plans = trimmed.plan_batch(random_queries(200, 11))
    assert trimmed.kept_[plans.component[plans.feasible]].all()


def test_finger_points_trim_tests_the_fingers_where_they_close(
        models: dict[str, GraspModel]) -> None:
    hand = _hand_box()
    # one spread, one flexion, one "finger" that is the whole hand box: the trim is then
    # exactly whether the hand box at each component's mean clears the other primitive
    fingers = (np.zeros(1), np.full(1, -0.35), hand[None, None, None])
    model = CompoundGraspModel(finger_points_m=fingers).fit(parse_compound(doc()), models)
    worst = np.array([model.primitives_[1 - o].r(m[:3] + hand @ o6_to_matrix(m[3:]).T).min()
                      for m, o in zip(model._qc.means, model.owner_, strict=True)])
    np.testing.assert_array_equal(model.kept_, worst > 1)
    with pytest.raises(ValueError, match="finger_points_m"):
        CompoundGraspModel(finger_points_m=(np.zeros(2), np.zeros(1), hand[None, None, None])
                           ).fit(parse_compound(doc()), models)
