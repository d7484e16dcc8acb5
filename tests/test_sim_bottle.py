"""The simulated bottle-cap rig: task physics, demonstrator, device clocks and sampling."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.sim.bottle.demonstration import (
    BOTTLES,
    JOINT_NAMES,
    PATCH_AREA_MM2,
    PATCH_NAMES,
    SETUPS,
    TRAINING_SETUPS,
    BottleDemonstration,
    friction_torque,
    make_bottle_demonstration,
    parse_setup,
)
from services.sim.devices import (
    DEVICES,
    device_clock,
    device_info,
    ground_truth_devices,
    sample_device,
)

HARD_FIRST_CYCLE = ("b2c3", "b3c1", "b3c2", "b3c3", "b3c4", "b4c3")


def _grid(demo: BottleDemonstration, rate_hz: float = 1000.0) -> np.ndarray:
    return np.arange(0.0, demo.duration_s, 1.0 / rate_hz)


def _fingers(patch_indices: tuple[int, ...]) -> set[str]:
    return {PATCH_NAMES[i].split("_")[1] for i in patch_indices}


def _far_from_taps(demo: BottleDemonstration, t: np.ndarray, margin_s: float = 0.15) -> np.ndarray:
    taps = np.concatenate([demo.tap_times_s, demo.end_tap_times_s])
    return np.all(np.abs(t[:, None] - taps[None, :]) > margin_s, axis=1)


def test_same_seed_gives_identical_signals_and_another_seed_differs() -> None:
    a, b, c = (make_bottle_demonstration("b3c2", 1, s) for s in (7, 7, 8))
    t = _grid(a, 200.0)
    for name in ("wrench", "cap_angle", "grip_force", "tactile", "skeleton", "contact"):
        np.testing.assert_array_equal(getattr(a, name)(t), getattr(b, name)(t))
    assert a.ground_truth() == b.ground_truth()
    assert not np.array_equal(a.wrench(t), c.wrench(t))
    for device in DEVICES:
        sa, sb = sample_device(a, device), sample_device(b, device)
        np.testing.assert_array_equal(sa.t_s, sb.t_s)
        np.testing.assert_array_equal(sa.clock_ns, sb.clock_ns)
        for key in sa.values:
            np.testing.assert_array_equal(sa.values[key], sb.values[key])
        assert not np.array_equal(sa.clock_ns, sample_device(c, device).clock_ns)


@pytest.mark.parametrize("setup", HARD_FIRST_CYCLE)
@pytest.mark.parametrize("trial", [1, 2, 3])
def test_first_cycle_needs_much_more_torque_than_later_cycles(setup: str, trial: int) -> None:
    peaks = [c.peak_torque_nm for c in make_bottle_demonstration(setup, trial).cycles]
    assert peaks[0] >= 1.5 * max(peaks[1:])


@pytest.mark.parametrize("trial", range(1, 6))
def test_honey_bottle_first_cycle_exceeds_three_newton_metres(trial: int) -> None:
    demo = make_bottle_demonstration("b4c3", trial)
    t = _grid(demo, 2000.0)
    assert demo.wrench(t)[:, 5].max() > 3.0
    assert demo.cycles[0].peak_torque_nm > 3.0


def test_friction_decays_over_the_first_radian_not_instantly() -> None:
    b3 = BOTTLES["b3"]
    excess = b3.breakaway_nm - b3.kinetic_nm
    at = friction_torque(b3, np.array([0.0, 0.15, 1.2]))
    assert at[0] == pytest.approx(b3.breakaway_nm)
    assert at[1] > b3.kinetic_nm + 0.5 * excess
    assert at[2] < b3.kinetic_nm + 0.05 * excess


def test_honey_sticks_again_between_turns_and_dry_threads_do_not() -> None:
    # Table 4.2 groups b4's later turns with the dry bottles' first: each later honey turn
    # opens by breaking a re-stuck film of about a dry bottle's break-away.
    b2, b4 = BOTTLES["b2"], BOTTLES["b4"]
    start = 3.0  # rad turned before this turn
    opening = friction_torque(b4, np.array([start, start + 1.5]), start)
    assert opening[0] == pytest.approx(b2.breakaway_nm, rel=0.1)
    assert opening[1] < b4.kinetic_nm + 0.05 * b4.restick_nm
    assert friction_torque(b2, np.array([start]), start)[0] == pytest.approx(
        float(friction_torque(b2, np.array([start]))[0]))


def test_first_turn_torque_stays_high_after_break_away() -> None:
    demo = make_bottle_demonstration("b3c3", 1)
    first = demo.cycles[0]
    t = np.linspace(first.rotation_start_s, first.rotation_end_s, 2000)
    torque, angle = demo.wrench(t)[:, 5], demo.cap_angle(t)
    early = (angle > 0.05) & (angle < 0.2)
    assert torque[early].min() > 0.5 * first.peak_torque_nm


def test_cycle_count_is_four_to_six_and_varies_between_trials() -> None:
    counts = [
        len(make_bottle_demonstration(setup, trial, 3).cycles)
        for setup in TRAINING_SETUPS
        for trial in range(1, 6)
    ]
    assert set(counts) <= {4, 5, 6}
    assert len(set(counts)) >= 2


@pytest.mark.parametrize("trial", [1, 2, 3])
def test_grip_depends_only_weakly_on_cap_size(trial: int) -> None:
    small = make_bottle_demonstration("b3c1", trial).cycles[0].peak_grip_n
    large = make_bottle_demonstration("b3c4", trial).cycles[0].peak_grip_n
    assert 10.0 < large < 100.0
    assert abs(small / large - 1.0) < 0.35


@pytest.mark.parametrize(("setup", "fingers"), [("b3c1", 2), ("b3c2", 3), ("b3c4", 4)])
def test_contact_patches_follow_cap_size_and_others_read_zero(setup: str, fingers: int) -> None:
    demo = make_bottle_demonstration(setup, 1)
    assert "thumb" in _fingers(demo.contact_patches)
    assert len(_fingers(demo.contact_patches)) == fingers
    t = _grid(demo)
    pressure = demo.tactile(t)
    others = np.setdiff1d(np.arange(len(PATCH_NAMES)), demo.contact_patches)
    in_contact = demo.contact(t)
    assert np.all(pressure[in_contact][:, others] == 0.0)
    assert np.all(pressure[in_contact][:, list(demo.contact_patches)].max(axis=0) > 1.0)
    idle = ~in_contact & _far_from_taps(demo, t)
    assert np.all(pressure[idle] == 0.0)


@pytest.mark.parametrize("setup", ["b3c1", "b3c3", "b4c3", "b5c5"])
def test_pressure_times_area_over_contact_patches_is_grip_force(setup: str) -> None:
    demo = make_bottle_demonstration(setup, 2)
    t = _grid(demo)
    t = t[demo.contact(t)]
    idx = list(demo.contact_patches)
    total_n = demo.tactile(t)[:, idx] @ np.asarray(PATCH_AREA_MM2)[idx] * 1e-3
    grip = demo.grip_force(t)
    assert grip.max() > 5.0
    np.testing.assert_allclose(total_n, grip, rtol=0.01, atol=1e-9)


def test_grip_and_torque_are_zero_outside_contact() -> None:
    demo = make_bottle_demonstration("b2c3", 1)
    t = _grid(demo)
    outside = ~demo.contact(t)
    assert np.all(demo.grip_force(t)[outside] == 0.0)
    assert np.all(demo.wrench(t)[outside][:, 5] == 0.0)
    for cycle in demo.cycles:
        mid = 0.5 * (cycle.contact_start_s + cycle.contact_end_s)
        assert demo.contact(np.array([mid]))[0]
        assert cycle.label == f"b2c3_{cycle.index}"


@pytest.mark.parametrize("setup", ["b1c3", "b3c1", "b4c3"])
def test_tap_pulses_peak_at_true_tap_times_in_every_channel(setup: str) -> None:
    demo = make_bottle_demonstration(setup, 1, 5)
    taps = np.concatenate([demo.tap_times_s, demo.end_tap_times_s])
    assert len(taps) == 6
    assert np.all(np.diff(demo.tap_times_s) >= 0.35) and np.all(np.diff(demo.tap_times_s) <= 0.6)
    patch = PATCH_NAMES.index("front_index_distal")
    hand = JOINT_NAMES.index("hand_right")
    for tap in taps:
        t = tap + np.arange(-0.3, 0.3, 1e-4)  # 10 kHz
        fz = demo.wrench(t)[:, 2]
        hand_z = demo.hand_pose(t)[0][:, 2]
        pressure = demo.tactile(t)[:, patch]
        kinect_y = demo.skeleton(t)[:, hand, 1]  # camera y is up
        assert 5.0 <= fz.max() <= 10.0
        assert 0.015 <= hand_z.max() - hand_z.min() <= 0.03
        assert kinect_y.max() - kinect_y.min() > 0.01
        for peak in (t[np.argmax(fz)], t[np.argmin(hand_z)], t[np.argmax(pressure)]):
            assert abs(peak - tap) < 2e-3


def test_taps_precede_cycles_and_cap_lifts_after_the_last_cycle() -> None:
    demo = make_bottle_demonstration("b3c3", 2)
    assert 0.8 < demo.tap_times_s[0] < 1.2
    assert demo.tap_times_s[-1] < demo.cycles[0].contact_start_s
    assert demo.lift_time_s >= demo.cycles[-1].contact_end_s - 1e-9
    assert demo.end_tap_times_s[0] > demo.cycles[-1].release_end_s
    before, after = demo.cap_pose(np.array([demo.lift_time_s - 0.1, demo.duration_s]))[0][:, 2]
    assert after - before > 0.005
    total = sum(c.turn_rad for c in demo.cycles)
    assert demo.cap_angle(np.array([demo.duration_s]))[0] == pytest.approx(total)
    no_end = make_bottle_demonstration("b3c3", 2, end_taps=False)
    assert no_end.end_tap_times_s.shape == (0,)
    assert no_end.duration_s < demo.duration_s


def test_cap_quaternion_encodes_the_accumulated_angle() -> None:
    demo = make_bottle_demonstration("b3c4", 1)
    t = _grid(demo, 100.0)
    _, q = demo.cap_pose(t)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    angle = np.unwrap(2.0 * np.arctan2(q[:, 2], q[:, 3]))
    np.testing.assert_allclose(angle, demo.cap_angle(t), atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("device", DEVICES)
def test_sequence_gaps_are_exactly_the_dropped_samples(device: str, seed: int) -> None:
    samples = sample_device(make_bottle_demonstration("b3c2", 1, seed), device)
    seq = samples.seq.astype(np.int64)
    assert samples.seq.dtype == np.uint64 and seq[0] == 0
    assert int((np.diff(seq) - 1).sum()) == samples.dropped
    assert np.all(np.diff(samples.t_s) > 0)
    assert len(samples.clock_ns) == len(samples.t_s) == len(seq)


def test_force_torque_sensor_does_drop_samples() -> None:
    dropped = [sample_device(make_bottle_demonstration("b3c2", 1, s), "ft").dropped
               for s in range(3)]
    assert sum(dropped) > 0


@pytest.mark.parametrize("device", DEVICES)
def test_clock_stamps_increase_and_fit_recovers_offset_and_drift(device: str) -> None:
    demo = make_bottle_demonstration("b4c3", 3, 11)
    samples = sample_device(demo, device)
    clock = device_clock(demo, device)
    assert samples.clock_ns.dtype == np.int64
    assert np.all(np.diff(samples.clock_ns) > 0)
    assert 0.3 <= abs(clock.offset_s) <= 5.0 and 10.0 <= abs(clock.drift_ppm) <= 80.0
    slope, intercept = np.polyfit(samples.t_s, samples.clock_ns * 1e-9, 1)
    assert abs(intercept - clock.offset_s) < 1e-3
    assert abs((slope - 1.0) * 1e6 - clock.drift_ppm) < 5.0


def test_device_values_have_documented_shapes_and_ranges() -> None:
    demo = make_bottle_demonstration("b3c3", 1)
    n_patches, n_joints = len(PATCH_NAMES), len(JOINT_NAMES)
    shapes = {
        "ft": {"wrench": (6,)},
        "mocap": {
            "cap_translation": (3,),
            "cap_rotation": (4,),
            "hand_translation": (3,),
            "hand_rotation": (4,),
        },
        "tactile": {"pressure_kpa": (n_patches,)},
        "kinect": {"positions": (n_joints, 3), "states": (n_joints,)},
    }
    for device, expected in shapes.items():
        samples = sample_device(demo, device)
        n = len(samples.t_s)
        assert samples.t_s[0] >= 0.0 and samples.t_s[-1] <= demo.duration_s
        assert {k: v.shape for k, v in samples.values.items()} == {
            k: (n, *s) for k, s in expected.items()
        }
    pressure = sample_device(demo, "tactile").values["pressure_kpa"]
    assert pressure.dtype == np.float32 and pressure.min() >= 0.0
    states = sample_device(demo, "kinect").values["states"]
    assert states.dtype == np.int32 and set(np.unique(states)) <= {0, 1, 2}
    assert (states == 2).mean() > 0.95


def test_parse_setup_error_names_the_bad_setup_and_the_valid_ones() -> None:
    assert parse_setup("b3c2").cap.diameter_mm == 42.0
    with pytest.raises(ValueError, match=r"'b9c9'.*b3c2"):
        parse_setup("b9c9")
    with pytest.raises(ValueError, match="b7c1"):
        make_bottle_demonstration("b7c1", 1)


def test_unknown_device_is_rejected_by_name() -> None:
    demo = make_bottle_demonstration("b1c3", 1)
    with pytest.raises(ValueError, match="'sonar'"):
        sample_device(demo, "sonar")
    with pytest.raises(ValueError, match="'sonar'"):
        device_info("sonar")


def test_ground_truth_and_device_descriptions_are_json() -> None:
    demo = make_bottle_demonstration("b6c3", 1)
    truth = json.loads(json.dumps(demo.ground_truth()))
    assert truth["session_id"] == "b6c3_t1" and len(truth["cycles"]) == len(demo.cycles)
    devices = json.loads(json.dumps(ground_truth_devices(demo)))
    assert set(devices) == set(DEVICES)
    assert devices["ft"]["dropped"] == sample_device(demo, "ft").dropped
    infos = {d: json.loads(json.dumps(device_info(d))) for d in DEVICES}
    assert len(infos["tactile"]["patch_names"]) == 36 == len(infos["tactile"]["patch_area_mm2"])
    assert infos["kinect"]["joint_names"] == list(JOINT_NAMES)
    assert infos["mocap"]["parent_frame_id"] == "mocap_world"
    assert set(SETUPS) >= set(TRAINING_SETUPS) | {"b5c5", "b6c3"}
