"""From Kinect skeleton streams to the filtered training motions of thesis §5.3."""

from __future__ import annotations

import dataclasses
from typing import Any, cast

import numpy as np
import pytest

from learning.arm_angles import points_from_angles
from learning.errors import PbdlabError
from learning.kinect_motion import (
    TRACKED,
    KinectMotionError,
    lowpass,
    motion_span,
    outlier_mask,
    skeleton_to_angles,
    training_motions,
)
from services.sim.bottle.demonstration import JOINT_NAMES
from services.sim.boxes.demonstration import BOX_SETUPS, BoxDemonstration, make_box_demonstration
from services.sim.devices import DEVICE_SPECS, DeviceSamples, TrackingState, sample_device

OFFSET_NS = 3_217_000_000  # device clocks do not start at 0


def _kinect(demo: BoxDemonstration, **kwargs: Any) -> DeviceSamples:
    # sample_device uses only setup, seed, trial, setup_spec.index, duration_s and skeleton(t)
    # of a box demonstration (cast: whichever World type devices.py declares).
    return sample_device(cast(Any, demo), "kinect", **kwargs)


def _rms_deg(a: np.ndarray, b: np.ndarray, axis: int | None = None) -> np.ndarray:
    return np.degrees(np.sqrt(np.mean((a - b) ** 2, axis=axis)))


def _rot(yaw: float, pitch: float) -> np.ndarray:
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    return rz @ rx


def _to_camera(points_b: dict[str, np.ndarray]) -> np.ndarray:
    """Body-frame joints → a tilted Kinect camera frame (x right, y up, z away), (n, 11, 3)."""
    n = len(points_b["shoulder_left"])
    pts = dict(points_b)
    for name, z in (("head", 0.2), ("neck", 0.05), ("torso", -0.26)):
        pts[name] = np.tile([0.0, 0.0, z], (n, 1))
    for side in ("left", "right"):
        pts[f"hand_{side}"] = 2.0 * pts[f"wrist_{side}"] - pts[f"elbow_{side}"]
    # B axes in the camera frame: forward = towards the camera (-z), left = camera -x, up = y;
    # then the camera is turned and tilted a little and the person stands 2.4 m away.
    b_to_cam = _rot(0.1, -0.15) @ np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    body = np.stack([pts[name] for name in JOINT_NAMES], axis=1)
    return body @ b_to_cam.T + np.array([0.1, 0.3, 2.4])


def test_skeleton_built_from_angles_gives_those_angles_back() -> None:
    rate_hz = 25.0  # stamps 40 ms apart: the grid falls on the samples
    t = np.arange(60) / rate_hz
    base = np.radians([40.0, 30.0, 20.0, 70.0, 35.0, 25.0, 30.0, 60.0])
    swing = np.radians([20.0, 25.0, 30.0, 30.0, 25.0, 20.0, 25.0, 35.0])
    angles = base + swing * np.sin(2.0 * np.pi * 0.4 * t[:, None] + np.arange(8))
    pts = points_from_angles(angles, shoulder_half_width_m=0.19, upper_arm_m=0.29,
                             forearm_m=0.26)
    stamps = OFFSET_NS + np.arange(len(t), dtype=np.int64) * 40_000_000
    state = np.full((len(t), len(JOINT_NAMES)), TRACKED)
    got_t, got = skeleton_to_angles(stamps, _to_camera(pts), state, JOINT_NAMES, rate_hz=rate_hz)
    np.testing.assert_allclose(got_t, t, atol=1e-12)
    np.testing.assert_allclose(got, angles, atol=1e-9)


def test_box_demonstration_skeleton_gives_its_true_angles_back() -> None:
    for setup in BOX_SETUPS:
        demo = make_box_demonstration(setup, 1)
        n = int(demo.duration_s * 25.0)
        t = np.arange(n) / 25.0
        stamps = OFFSET_NS + np.arange(n, dtype=np.int64) * 40_000_000
        state = np.full((n, len(JOINT_NAMES)), TRACKED)
        _, got = skeleton_to_angles(stamps, demo.skeleton(t), state, JOINT_NAMES, rate_hz=25.0)
        np.testing.assert_allclose(got, demo.angles(t), atol=1e-9)


def test_psi_pose_gives_yaw_90_pitch_minus_45_roll_0_elbow_45() -> None:
    # Built by hand: upper arms out to the sides 45° above horizontal, forearms straight up.
    up45 = np.array([0.0, np.cos(np.pi / 4), np.sin(np.pi / 4)])
    pts: dict[str, np.ndarray] = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        mirror = np.array([1.0, sign, 1.0])
        pts[f"shoulder_{side}"] = np.array([0.0, 0.19 * sign, 0.0])
        pts[f"elbow_{side}"] = pts[f"shoulder_{side}"] + 0.29 * up45 * mirror
        pts[f"wrist_{side}"] = pts[f"elbow_{side}"] + np.array([0.0, 0.0, 0.26])
    n = 40
    skeleton = _to_camera({k: np.tile(v, (n, 1)) for k, v in pts.items()})
    stamps = OFFSET_NS + np.round(np.arange(n) * 1e9 / 30.0).astype(np.int64)
    state = np.full((n, len(JOINT_NAMES)), TRACKED)
    _, got = skeleton_to_angles(stamps, skeleton, state, JOINT_NAMES)
    np.testing.assert_allclose(got, np.tile(np.radians([90.0, -45.0, 0.0, 45.0] * 2), (n, 1)),
                               atol=1e-9)


def test_noisy_kinect_angles_are_within_a_few_degrees_after_the_5_hz_filter() -> None:
    for setup in BOX_SETUPS:
        demo = make_box_demonstration(setup, 1)
        got = _kinect(demo)
        t, q = skeleton_to_angles(got.clock_ns, got.values["positions"], got.values["states"],
                                  JOINT_NAMES)
        assert t[0] == 0.0 and np.allclose(np.diff(t), 1 / 30)
        truth = demo.angles(got.t_s[0] + t)  # the device clock's drift is < 0.5 ms here
        filtered = lowpass(q, 30.0, 5.0)
        assert _rms_deg(filtered, truth) < 3.5
        assert np.all(_rms_deg(filtered, truth, axis=0) < 5.0)
        assert _rms_deg(filtered, truth) < 0.75 * _rms_deg(q, truth)


def test_jumps_the_tracker_did_not_flag_are_rejected() -> None:
    spec = dataclasses.replace(DEVICE_SPECS["kinect"], glitch_prob=0.02)  # ten times as many
    for setup in BOX_SETUPS:
        demo = make_box_demonstration(setup, 1)
        got = _kinect(demo, spec=spec)
        pos, state = got.values["positions"], got.values["states"]
        glitch = state == TrackingState.INFERRED
        big = glitch & (np.linalg.norm(pos - demo.skeleton(got.t_s), axis=2) > 0.04)
        # A tracker that marks its jumps TRACKED: only the outlier tests can find them.
        blind = np.where(state == TrackingState.NOT_TRACKED, state, TRACKED)
        found = outlier_mask(pos, blind == TRACKED, JOINT_NAMES)
        assert found[big].mean() > 0.9
        assert found[~glitch].mean() < 0.01
        errors = []
        for kwargs in ({}, {"jump_m": 1e3, "bone_tolerance_m": 1e3}):
            t, q = skeleton_to_angles(got.clock_ns, pos, blind, JOINT_NAMES, **kwargs)
            errors.append(_rms_deg(lowpass(q, 30.0, 5.0), demo.angles(got.t_s[0] + t)))
        assert errors[0] < errors[1]


def _stream(setup: str = "box_small") -> tuple[BoxDemonstration, DeviceSamples]:
    demo = make_box_demonstration(setup, 2)
    return demo, _kinect(demo)


def test_short_gaps_are_bridged_and_long_ones_name_the_joint_and_time() -> None:
    demo, got = _stream()
    t_rel = (got.clock_ns - got.clock_ns[0]) * 1e-9
    elbow = JOINT_NAMES.index("elbow_left")
    state = got.values["states"].copy()
    state[(t_rel > 1.5) & (t_rel < 1.8), elbow] = TrackingState.NOT_TRACKED
    t, q = skeleton_to_angles(got.clock_ns, got.values["positions"], state, JOINT_NAMES)
    assert _rms_deg(lowpass(q, 30.0, 5.0), demo.angles(got.t_s[0] + t)) < 4.0
    state[(t_rel > 1.5) & (t_rel < 2.2), elbow] = TrackingState.NOT_TRACKED
    with pytest.raises(KinectMotionError, match=r"elbow_left.*t = 1\.[45]\d* s") as err:
        skeleton_to_angles(got.clock_ns, got.values["positions"], state, JOINT_NAMES)
    assert isinstance(err.value, PbdlabError)


def test_malformed_streams_are_errors() -> None:
    _, got = _stream()
    pos, state = got.values["positions"], got.values["states"]
    with pytest.raises(KinectMotionError, match="increasing"):
        skeleton_to_angles(got.clock_ns[::-1], pos, state, JOINT_NAMES)
    with pytest.raises(KinectMotionError, match="torso"):
        skeleton_to_angles(got.clock_ns, pos[:, :2], state[:, :2], JOINT_NAMES[:2])
    with pytest.raises(KinectMotionError, match="shape|expected positions"):
        skeleton_to_angles(got.clock_ns, pos[:-1], state, JOINT_NAMES)


def test_lowpass_is_zero_phase_and_minus_6_db_at_the_cutoff() -> None:
    rate = 30.0
    t = np.arange(600) / rate
    at_cutoff = lowpass(np.sin(2.0 * np.pi * 2.0 * t), rate, 2.0)
    middle = slice(150, 450)
    # Forwards and backwards: the squared magnitude, 1/√2² = 1/2, and no delay.
    assert np.abs(at_cutoff[middle]).max() == pytest.approx(0.5, abs=0.01)
    np.testing.assert_allclose(at_cutoff[middle], 0.5 * np.sin(2.0 * np.pi * 2.0 * t[middle]),
                               atol=0.01)
    slow = lowpass(np.sin(2.0 * np.pi * 0.2 * t), rate, 5.0)
    np.testing.assert_allclose(slow[middle], np.sin(2.0 * np.pi * 0.2 * t[middle]), atol=1e-3)
    assert np.abs(lowpass(np.sin(2.0 * np.pi * 10.0 * t), rate, 1.0)[middle]).max() < 0.01
    with pytest.raises(KinectMotionError, match="cutoff"):
        lowpass(np.zeros((60, 8)), rate, 15.0)


def test_training_motions_are_three_filtered_versions_trimmed_alike_to_the_grasp() -> None:
    for setup in BOX_SETUPS:
        demo, got = _stream(setup)
        t, q = skeleton_to_angles(got.clock_ns, got.values["positions"], got.values["states"],
                                  JOINT_NAMES)
        motions = training_motions(t, q)
        assert len(motions) == 3 and len({m.shape for m in motions}) == 1
        start, stop = motion_span(t, lowpass(q, 30.0, 1.0))
        assert len(motions[0]) == stop - start
        np.testing.assert_allclose(motions[1], lowpass(q, 30.0, 5.0)[start:stop])
        # From shortly before the arms leave Ψ to shortly after the box is held still.
        first, last = got.t_s[0] + t[start], got.t_s[0] + t[stop - 1]
        assert demo.phases.reach_start_s - 0.6 < first < demo.phases.reach_start_s
        assert demo.phases.lift_end_s < last < demo.phases.lift_end_s + 0.8
        assert stop - start < len(t) - 15
        # The 10 Hz version keeps more of the noise than the 1 Hz one.
        roughness = [np.abs(np.diff(m, 2, axis=0)).mean() for m in motions]
        assert roughness[0] < roughness[1] < roughness[2]


def test_a_motion_without_movement_is_an_error() -> None:
    t = np.arange(90) / 30.0
    with pytest.raises(KinectMotionError, match="movement"):
        training_motions(t, np.zeros((90, 8)))
    with pytest.raises(KinectMotionError, match="uniform"):
        training_motions(t**1.5, np.zeros((90, 8)))
