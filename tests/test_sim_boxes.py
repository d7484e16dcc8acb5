"""The simulated bimanual box grasps (thesis §5.3): geometry, timing, variation, Kinect sampling."""

from __future__ import annotations

import json
from typing import Any, cast

import numpy as np
import pytest

from learning.errors import PbdlabError
from services.sim.bottle.demonstration import JOINT_NAMES, SETUPS
from services.sim.boxes.demonstration import (
    BOX_SETUPS,
    BOX_TASKS,
    CAMERA_POSITION_M,
    PSI_ANGLES_RAD,
    SQUEEZE_M,
    BoxDemonstration,
    BoxTaskError,
    is_box_setup,
    make_box_demonstration,
    parse_box_task,
)
from services.sim.devices import TrackingState, sample_device

HANDS = [JOINT_NAMES.index("hand_left"), JOINT_NAMES.index("hand_right")]
TRIALS = range(1, 6)


def _separation_m(demo: BoxDemonstration, t: np.ndarray) -> np.ndarray:
    hands = demo.skeleton(t)[:, HANDS]
    return np.linalg.norm(hands[:, 0] - hands[:, 1], axis=1)


def _hand_height_m(demo: BoxDemonstration, t: np.ndarray) -> np.ndarray:
    """Heights (n, 2) of the hands above the floor: the camera is level, y up."""
    return demo.skeleton(t)[:, HANDS, 1] + CAMERA_POSITION_M[2]


def test_same_setup_trial_and_seed_give_the_same_motion_and_others_differ() -> None:
    a, b = make_box_demonstration("box_small", 2, 7), make_box_demonstration("box_small", 2, 7)
    t = np.linspace(0.0, a.duration_s, 200)
    np.testing.assert_array_equal(a.angles(t), b.angles(t))
    np.testing.assert_array_equal(a.skeleton(t), b.skeleton(t))
    assert a.ground_truth() == b.ground_truth()
    for other in (make_box_demonstration("box_small", 3, 7),
                  make_box_demonstration("box_small", 2, 8)):
        assert other.duration_s != a.duration_s
        assert np.abs(other.angles(t) - a.angles(t)).max() > np.radians(1.0)


@pytest.mark.parametrize("setup", BOX_SETUPS)
def test_hands_close_on_the_side_faces_at_box_length_minus_squeeze(setup: str) -> None:
    spec = parse_box_task(setup)
    for trial in TRIALS:
        demo = make_box_demonstration(setup, trial)
        truth = demo.ground_truth()
        expected = spec.length_m - 2.0 * SQUEEZE_M
        assert truth["hand_separation_at_contact_m"] == pytest.approx(expected)
        held = np.linspace(demo.phases.contact_s, demo.duration_s, 50)
        # Held while squeezing, lifting and holding: the box does not slip.
        np.testing.assert_allclose(_separation_m(demo, held), expected, atol=1e-6)
        # At contact the palms are at the face centres' height (the torso sway moves them mm).
        height = _hand_height_m(demo, np.array([demo.phases.contact_s]))[0]
        np.testing.assert_allclose(height, truth["box"]["centre_height_m"], atol=0.01)


def test_big_box_arms_open_wider_than_the_box_then_close_and_small_box_goes_directly() -> None:
    big, small = BOX_TASKS["box_big"], BOX_TASKS["box_small"]
    for trial in TRIALS:
        demo = make_box_demonstration("box_big", trial)
        t = np.linspace(demo.phases.reach_start_s, demo.phases.contact_s, 300)
        sep = _separation_m(demo, t)
        k = int(np.argmax(sep))
        assert sep[k] > big.length_m + 0.2
        assert sep[k] > sep[0] + 0.03  # wider than even the Ψ pose
        assert 0 < k < len(t) - 1
        assert np.all(np.diff(sep[k:]) < 1e-9)  # then only closing
        demo = make_box_demonstration("box_small", trial)
        t = np.linspace(demo.phases.reach_start_s, demo.phases.contact_s, 300)
        sep = _separation_m(demo, t)
        assert np.all(np.diff(sep) < 1e-9)
        assert sep[-1] == pytest.approx(small.length_m - 2.0 * SQUEEZE_M)


def test_high_box_takes_less_time_than_low_box() -> None:
    for trial in TRIALS:
        high = make_box_demonstration("box_high", trial)
        low = make_box_demonstration("box_low", trial)
        reach_high = high.phases.contact_s - high.phases.reach_start_s
        reach_low = low.phases.contact_s - low.phases.reach_start_s
        assert reach_high < 0.9 * reach_low
        assert high.duration_s < low.duration_s
    for setup in BOX_SETUPS:
        for trial in TRIALS:
            assert 3.0 < make_box_demonstration(setup, trial).duration_s < 5.5


@pytest.mark.parametrize("setup", BOX_SETUPS)
def test_lift_raises_both_hands_by_the_stated_height(setup: str) -> None:
    for trial in TRIALS:
        demo = make_box_demonstration(setup, trial)
        lift = demo.ground_truth()["lift_m"]
        before, after = _hand_height_m(demo, np.array([demo.phases.lift_start_s,
                                                       demo.phases.lift_end_s]))
        np.testing.assert_allclose(after - before, lift, atol=0.005)
        if setup == "box_high":  # joint limits: a smaller lift (thesis §5.3.2)
            assert 0.05 < lift < 0.1
        else:
            assert lift == pytest.approx(0.15, abs=0.011)


def test_motion_starts_in_the_psi_pose_and_holds_it() -> None:
    joints = {n: i for i, n in enumerate(JOINT_NAMES)}
    for setup in BOX_SETUPS:
        demo = make_box_demonstration(setup, 1)
        t = np.linspace(0.0, demo.phases.reach_start_s, 20)
        q = demo.angles(t)
        np.testing.assert_allclose(q, np.tile(q[0], (len(t), 1)), atol=1e-12)
        np.testing.assert_allclose(q[0], PSI_ANGLES_RAD, atol=np.radians(3.01))
        sk = demo.skeleton(t[:1])[0]
        for side in ("left", "right"):  # forearms up, hands above the head
            assert sk[joints[f"wrist_{side}"], 1] > sk[joints[f"elbow_{side}"], 1] + 0.2
            assert sk[joints[f"hand_{side}"], 1] > sk[joints["head"], 1]


def _normalised(setup: str, trial: int) -> np.ndarray:
    demo = make_box_demonstration(setup, trial)
    return demo.angles(np.linspace(demo.phases.reach_start_s, demo.phases.lift_end_s, 100))


def test_four_primitives_are_distinct_in_angle_space() -> None:
    motions = {s: [_normalised(s, trial) for trial in TRIALS] for s in BOX_SETUPS}

    def rms_deg(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.degrees(np.sqrt(np.mean((a - b) ** 2))))

    means = {s: np.mean(m, axis=0) for s, m in motions.items()}
    spread = max(rms_deg(m, means[s]) for s, ms in motions.items() for m in ms)
    gaps = [rms_deg(means[a], means[b]) for a in BOX_SETUPS for b in BOX_SETUPS if a < b]
    assert min(gaps) > 2.0 * spread
    for s, ms in motions.items():  # leave-one-out: each trial is nearest its own primitive
        for k, m in enumerate(ms):
            loo = {o: np.mean([x for j, x in enumerate(motions[o]) if (o, j) != (s, k)], axis=0)
                   for o in BOX_SETUPS}
            assert min(loo, key=lambda o: rms_deg(m, loo[o])) == s


def test_ground_truth_is_json_and_describes_the_task() -> None:
    demo = make_box_demonstration("box_big", 1)
    truth = json.loads(json.dumps(demo.ground_truth()))
    assert truth["primitive"] == "big" and truth["label"] == "grasp big box"
    assert truth["box"]["length_m"] == 0.40 and truth["box"]["stand_top_m"] == 0.84
    names = [k["name"] for k in truth["key_poses"]]
    assert names == ["psi", "reach_start", "open", "contact", "lift_start", "lift_end", "end"]
    times = [k["t_s"] for k in truth["key_poses"]]
    assert times == sorted(times) and times[-1] == pytest.approx(demo.duration_s)
    assert truth["phases"]["contact_s"] == demo.phases.contact_s
    assert demo.tap_times_s.shape == (0,) and demo.end_tap_times_s.shape == (0,)
    assert demo.session_id == "box_big_t1"


def test_kinect_samples_a_box_demonstration_at_30_hz_with_glitches() -> None:
    glitches = 0
    for setup in BOX_SETUPS:
        for trial in TRIALS:
            demo = make_box_demonstration(setup, trial)
            # sample_device uses only setup, seed, trial, setup_spec.index, duration_s and
            # skeleton(t) of a box demonstration.
            got = sample_device(cast(Any, demo), "kinect")
            assert got.values["positions"].shape == (len(got.t_s), len(JOINT_NAMES), 3)
            assert np.median(np.diff(got.clock_ns)) * 1e-9 == pytest.approx(1 / 30, rel=0.02)
            assert got.t_s[-1] > demo.duration_s - 0.1
            inferred = got.values["states"] == TrackingState.INFERRED
            jump = np.linalg.norm(got.values["positions"] - demo.skeleton(got.t_s), axis=2)
            assert np.all(jump[inferred] > 0.01) and np.all(jump[inferred] < 0.12)
            glitches += int(inferred.sum())
    assert glitches >= 10


def test_box_setups_are_looked_up_by_name_and_unknown_ones_list_the_valid() -> None:
    assert parse_box_task("box_high").primitive == "high"
    assert is_box_setup("box_low") and not is_box_setup("box_low_t1")
    assert not is_box_setup("b3c2")
    with pytest.raises(BoxTaskError) as err:
        parse_box_task("box_tiny")
    assert isinstance(err.value, PbdlabError) and isinstance(err.value, ValueError)
    for name in BOX_SETUPS:
        assert name in str(err.value)
    with pytest.raises(BoxTaskError, match="trial"):
        make_box_demonstration("box_small", 0)
    indices = [t.index for t in BOX_TASKS.values()]
    assert len(set(indices)) == 4 and min(indices) >= 100
    assert not set(indices) & {s.index for s in SETUPS.values()}
