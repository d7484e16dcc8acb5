"""Compound objects in the grasp world and executing planned grasps (thesis §3.3, §3.5)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from learning.grasp import GraspModel
from services.sim.grasp.catalogue import compound_path
from services.sim.grasp.data import generate
from services.sim.grasp.execute import bench_plans, draw_queries, execute
from services.sim.grasp.world import GraspWorld, ObjectSpec, compound_spec

FROM_BELOW = np.array([1.0, 0.0, 0.0, 0.0])  # palm normal +z: the hand points up
# The novel object's cylinder (r 4 cm, z in ±7.5 cm) under its sphere: palm 11.5 cm below
# the cylinder's bottom, so the straight fingers reach 4 cm up its side.
BELOW_CYLINDER_M = np.array([0.0, 0.0, -0.19])
SMALL_CYLINDER = ObjectSpec("cylinder", (0.03, 0.15))


def _novel() -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(compound_path("novel_object").read_text())
    return doc


def test_compound_spec_round_trips_and_keeps_its_parts() -> None:
    spec = compound_spec(compound_path("novel_object"))
    assert [(p.name, p.kind) for p in spec.parts] == [("cylinder1", "cylinder"),
                                                      ("sphere1", "sphere")]
    assert spec.parts[0].size_m == pytest.approx((0.04, 0.15))
    assert spec.parts[1].position_m == pytest.approx((0.0, 0.0, 0.135))
    assert ObjectSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    # simple objects keep the manifest layout they had (no "parts" key)
    assert "parts" not in SMALL_CYLINDER.to_dict()


def test_hand_around_the_compound_cylinder_part_closes_on_it_and_lifts_it() -> None:
    with GraspWorld() as world:
        world.set_object(compound_spec(_novel()))
        assert world.rho_m == pytest.approx(0.135 + 0.07)
        up = world.surface_distance_m(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
        np.testing.assert_allclose(up, [0.205, 0.04], atol=1e-3)  # sphere top; cylinder side
        o = execute(world, BELOW_CYLINDER_M, FROM_BELOW, np.zeros(4), lift=True)
        r = world.try_grasp(BELOW_CYLINDER_M, FROM_BELOW, 0.0)
    assert not o.in_collision and o.force_closure and o.epsilon > 0
    assert r.n_fingers_in_contact == 3
    np.testing.assert_allclose(np.hypot(*r.contact_points_m[:, :2].T), 0.04, atol=1e-3)
    assert np.all(r.contact_points_m[:, 2] < -0.03)  # on the cylinder, well below the sphere
    assert o.lifted is True  # the body is dynamic in the lift test


def test_executing_a_training_grasp_reproduces_its_epsilon() -> None:
    ds = generate(SMALL_CYLINDER, 200, seed=0, jobs=1)
    assert ds.n_kept > 0
    with GraspWorld() as world:
        world.set_object(SMALL_CYLINDER)
        o = execute(world, ds.h_m[0], ds.quat_wxyz[0], ds.theta_rad[0],
                    mu=ds.params.mu, n_edges=ds.params.n_edges)
    assert o.force_closure
    # not bit-equal: a fresh world's solver warm start differs slightly from the generator's
    assert o.epsilon == pytest.approx(ds.epsilon[0], rel=0.02)


def test_planned_grasps_from_a_small_cylinder_model_give_some_force_closure() -> None:
    ds = generate(SMALL_CYLINDER, 400, seed=0, jobs=1)
    X = ds.features()
    model = GraspModel(8, random_state=0).fit(X)
    row = bench_plans(SMALL_CYLINDER, model, 20, seed=1, jobs=2, lift=True,
                      training_size=ds.n_kept, training_epsilon_mean=float(ds.epsilon.mean()))
    assert row["queries"] == 20 and row["components"] == 8
    assert row["training_size"] == ds.n_kept
    assert row["force_closure_rate"] > 0
    assert row["result_epsilon_mean"] > 0
    assert row["lift_rate"] is not None and 0 <= row["lift_rate"] <= 1
    assert row["projected_rate"] == 1.0  # random starts lie outside every 1σ region
    assert 0 < row["plan_us_median"] <= row["plan_us_p99"]
    # the same seed gives the same outcomes in one process
    again = bench_plans(SMALL_CYLINDER, model, 20, seed=1, jobs=1, lift=True)
    assert again["force_closure_rate"] == row["force_closure_rate"]
    assert again["lift_rate"] == row["lift_rate"]


def test_queries_start_3_to_50_cm_beyond_the_surface() -> None:
    with GraspWorld() as world:
        world.set_object(SMALL_CYLINDER)
        pos, quat = draw_queries(world, 200, np.random.default_rng(0))
        u = pos / np.linalg.norm(pos, axis=1, keepdims=True)
        gap = np.linalg.norm(pos, axis=1) - world.surface_distance_m(u)
    assert gap.min() >= 0.03 - 1e-9 and gap.max() <= 0.50 + 1e-9
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0)


def test_compound_with_a_negative_size_is_refused_naming_the_field() -> None:
    doc = _novel()
    doc["primitives"][1]["a"][2] = -0.07
    with pytest.raises(ValueError, match=r"primitives\[1\]\.a\[2\].*-0\.07"):
        compound_spec(doc)


def test_compound_with_an_unknown_primitive_is_refused_naming_it() -> None:
    doc = _novel()
    doc["primitives"][0]["name"] = "cylinder9"
    with pytest.raises(ValueError, match=r"primitives\[0\]\.name.*'cylinder9'"):
        compound_spec(doc)
    spec = compound_spec(doc, names={"cylinder9", "sphere1"})  # a caller's own primitives
    assert spec.parts[0].name == "cylinder9"


def test_the_planning_scan_chooses_k_and_sigma_by_executed_plans(sphere_grasps) -> None:
    from services.sim.grasp.data import read_dataset
    from services.trainer.grasp import fit_grasp

    ds = read_dataset(sphere_grasps.data)
    fitted = fit_grasp(ds, [], select="planning", components=(2, 4), sigmas=(1.0, 0.5),
                       queries=12, jobs=1)
    scan = fitted.report["selection"]
    assert scan["by"] == "planning"
    assert sorted(scan["components"]) == [2, 4] and sorted(scan["sigmas"]) == [0.5, 1.0]
    rates = np.asarray(scan["force_closure_rate"], dtype=float)
    assert rates.shape == (2, 2) and ((rates >= 0) & (rates <= 1)).all()
    k, sigma = scan["chosen"]["components"], scan["chosen"]["sigma"]
    assert fitted.report["sigma"] == sigma and fitted.report["components"] <= k
    # the chosen model plans most often force closure of every candidate scanned
    assert rates.max() == rates[scan["components"].index(k), scan["sigmas"].index(sigma)]

