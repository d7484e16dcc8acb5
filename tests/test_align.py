"""Tap-synchronised alignment: synthetic streams with known clocks, and a real recorded trial."""

from __future__ import annotations

import json
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from recorder.align import align
from recorder.aligned_io import read_aligned, write_aligned
from recorder.alignment import AlignmentError, AlignParams
from recorder.reading import read_recording
from recorder.resample import cap_angle, lowpass, resample_linear, resample_rotation, slerp
from recorder.taps import PulseSpec, fit_pulse, raised_cosine
from services.sim.bottle.demonstration import make_bottle_demonstration as make_demonstration
from services.sim.devices import DEVICE_SPECS, DeviceClock, device_clock
from services.sim.recording import simulated_recording
from tests.conftest import pbdlab_cmd
from tests.test_view import run_rerun

SETUP, TRIAL, SEED = "b3c2", 2, 4


def true_offset_s(demo, device: str, ref: str, clocks=None) -> float:
    """Device clock minus reference clock at the last start tap (jitter-free), s."""
    clocks = clocks or {}
    t3 = demo.tap_times_s[2]
    c = clocks.get(device) or device_clock(demo, device)
    r = clocks.get(ref) or device_clock(demo, ref)
    return float(c.reading_s(t3) - r.reading_s(t3))


@pytest.fixture(scope="module")
def sim_aligned():
    rec = simulated_recording(SETUP, TRIAL, SEED)
    return rec, align(rec), make_demonstration(SETUP, TRIAL, SEED)


# --- pure parts -----------------------------------------------------------------------------


def test_pulse_fit_times_a_30hz_pulse_well_below_one_frame() -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.030, 0.037, 120))
    centre = t[60] + 0.0123  # between frames
    x = raised_cosine(t, centre, 0.15, 0.02) + 0.3
    p = fit_pulse(t, x, t[60], PulseSpec(width_s=(0.08, 0.3)))
    assert p is not None
    assert abs(p.time_s - centre) < 1e-4  # a frame is 33 ms
    assert abs(p.width_s - 0.15) < 1e-3


def test_a_pulse_on_too_few_samples_is_not_a_timing() -> None:
    # three samples at 30 Hz under a 60 ms pulse: any centre fits them exactly
    t = np.array([0.0, 0.033, 0.066, 0.1, 0.133, 0.166, 0.2, 0.233, 0.266])
    x = raised_cosine(t, 0.12, 0.06, 0.02)
    assert fit_pulse(t, x, 0.12, PulseSpec(width_s=(0.05, 0.3))) is None


def test_gaps_stay_gaps_and_are_not_filled() -> None:
    t = np.concatenate([np.arange(0, 1, 0.01), np.arange(1.2, 2, 0.01)])  # 200 ms hole
    x = np.sin(t)
    grid = np.arange(0, 2, 0.01)
    out, ok = resample_linear(t, x, grid, max_gap_samples=4)
    hole = (grid > 0.995) & (grid < 1.195)
    assert not ok[hole].any() and np.isnan(out[hole]).all()
    assert ok[~hole & (grid <= t[-1])].all()
    np.testing.assert_allclose(out[ok], np.sin(grid[ok]), atol=1e-4)
    filtered = lowpass(out, ok, 10.0, 2)
    assert np.isnan(filtered[hole]).all() and np.isfinite(filtered[ok]).all()


def test_rotations_interpolate_on_the_sphere() -> None:
    angles = np.array([0.0, 2.0])  # about z, 2 rad apart
    q = np.stack([np.zeros(2), np.zeros(2), np.sin(angles / 2), np.cos(angles / 2)], axis=1)
    grid = np.linspace(0.0, 1.0, 11)
    out, ok = resample_rotation(np.array([0.0, 1.0]), q, grid, max_gap_samples=4)
    assert ok.all()
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    # slerp turns at a constant rate: the angle is linear in time (lerp of components is not)
    np.testing.assert_allclose(cap_angle(out, np.array([0.0, 0.0, 1.0])), 2.0 * grid, atol=1e-9)
    # the short way round, whichever sign the second quaternion has
    np.testing.assert_allclose(slerp(q[:1], -q[1:], np.array([0.5])),
                               slerp(q[:1], q[1:], np.array([0.5])), atol=1e-12)


def test_cap_angle_accumulates_past_a_full_turn() -> None:
    theta = np.linspace(0.0, 9.0, 400)  # more than 2π
    q = np.stack([np.zeros_like(theta), np.zeros_like(theta), np.sin(theta / 2),
                  np.cos(theta / 2)], axis=1)
    np.testing.assert_allclose(cap_angle(q, np.array([0.0, 0.0, 1.0])), theta, atol=1e-9)


def test_lowpass_is_zero_phase() -> None:
    t = np.arange(0, 4, 0.01)
    x = raised_cosine(t, 2.0, 0.6, 1.0)
    y = lowpass(x, np.ones(len(t), bool), 3.0, 2)
    assert t[np.argmax(y)] == pytest.approx(2.0, abs=0.005)


# --- clocks on simulated streams ------------------------------------------------------------


def test_every_channel_offset_is_recovered(sim_aligned) -> None:
    _, aligned, demo = sim_aligned
    ref = aligned.reference
    for name, clock in aligned.clocks.items():
        tol = 5e-3 if name == "kinect" else 5e-4
        assert clock.offset_s == pytest.approx(true_offset_s(demo, name, ref), abs=tol), name


def test_last_tap_pulse_defines_time_zero(sim_aligned) -> None:
    rec, aligned, demo = sim_aligned
    for name, clock in aligned.clocks.items():
        pulses = np.asarray(clock.pulses_s)
        assert len(pulses) == 6  # three start taps, three end taps
        assert np.argmin(np.abs(pulses)) == 2  # the third pulse is t = 0
        # a single 30 Hz skeleton dip is timed to ~10 ms; its clock comes from the hand path
        tol = 0.05 if name == "kinect" else 5e-4
        assert abs(pulses[2]) < tol, name
        assert np.diff(pulses[:3]) == pytest.approx(np.diff(demo.tap_times_s), abs=tol)
    # the resampled push-down force peaks at t = 0 (on the 10 ms grid)
    fz = aligned.streams["wrench"][:, 2]
    near = np.abs(aligned.t_s) < 0.2
    assert abs(aligned.t_s[near][np.argmax(fz[near])]) <= 0.01


def test_a_shifted_channel_is_shifted_back() -> None:
    demo = make_demonstration(SETUP, TRIAL, SEED)
    base = {d: device_clock(demo, d) for d in ("ft", "mocap", "tactile", "kinect")}
    moved = dict(base, tactile=replace(base["tactile"], offset_s=base["tactile"].offset_s + 3.21))
    a = align(simulated_recording(SETUP, TRIAL, SEED, clocks=base))
    b = align(simulated_recording(SETUP, TRIAL, SEED, clocks=moved))
    assert b.clocks["tactile"].offset_s - a.clocks["tactile"].offset_s == pytest.approx(
        3.21, abs=5e-4)
    # and on the common clock the two tactile streams coincide
    ta, tb = a.streams["tactile_kpa"], b.streams["tactile_kpa"]
    both = a.valid["tactile_kpa"] & b.valid["tactile_kpa"]
    np.testing.assert_allclose(ta[both], tb[both], atol=0.5)


def test_drift_is_estimated_from_the_end_taps() -> None:
    demo = make_demonstration(SETUP, TRIAL, SEED)
    drifts = (("ft", 0.0), ("mocap", 300.0), ("tactile", -200.0), ("kinect", 50.0))
    clocks = {d: DeviceClock(offset_s=1.0 + k, drift_ppm=ppm,
                             jitter_s=DEVICE_SPECS[d].stamp_jitter_s)
              for k, (d, ppm) in enumerate(drifts)}
    aligned = align(simulated_recording(SETUP, TRIAL, SEED, clocks=clocks))
    assert aligned.reference == "ft"
    assert aligned.clocks["mocap"].drift_ppm == pytest.approx(300.0, abs=15.0)
    assert aligned.clocks["tactile"].drift_ppm == pytest.approx(-200.0, abs=15.0)
    for name in ("mocap", "tactile"):
        assert aligned.clocks[name].offset_s == pytest.approx(
            true_offset_s(demo, name, "ft", clocks), abs=5e-4)
    no_end = align(simulated_recording(SETUP, TRIAL, SEED, clocks=clocks, end_taps=False))
    assert no_end.clocks["mocap"].drift_ppm is None


def test_cycles_match_the_simulated_contacts(sim_aligned) -> None:
    _, aligned, demo = sim_aligned
    t3 = demo.tap_times_s[2]
    assert [s.label for s in aligned.segments] == [c.label for c in demo.cycles]
    assert [s.phase for s in aligned.segments] == ["I"] + ["II"] * (len(demo.cycles) - 1)
    for seg, cyc in zip(aligned.segments, demo.cycles, strict=True):
        assert seg.start_s == pytest.approx(cyc.contact_start_s - t3, abs=0.04)
        assert seg.end_s == pytest.approx(cyc.contact_end_s - t3, abs=0.04)
    # the resampled cap rotation is one smooth path through every half turn
    q = aligned.streams["cap_rotation"][aligned.valid["cap_rotation"]]
    assert np.min(np.sum(q[1:] * q[:-1], axis=1)) > 0.9
    # the derived signals follow the simulated cap and torque
    t_world = aligned.t_s + t3
    ok = aligned.valid["cap_angle_rad"] & (t_world > 0) & (t_world < demo.duration_s)
    np.testing.assert_allclose(aligned.derived["cap_angle_rad"][ok],
                               demo.cap_angle(t_world[ok]), atol=0.02)
    torque = demo.wrench(t_world[ok])[:, 5]
    assert np.max(np.abs(aligned.derived["torque_nm"][ok] - torque)) < 0.1
    assert aligned.derived["grip_force_n"][ok].max() == pytest.approx(
        max(c.peak_grip_n for c in demo.cycles), rel=0.1)


def test_cycles_of_a_four_finger_grasp_end_with_the_contact() -> None:
    # sixteen patches of clipped glove noise sum to a standing force above the off threshold
    demo = make_demonstration("b3c4", 2, 0)
    aligned = align(simulated_recording("b3c4", 2, 0))
    t3 = demo.tap_times_s[2]
    assert [s.label for s in aligned.segments] == [c.label for c in demo.cycles]
    for seg, cyc in zip(aligned.segments, demo.cycles, strict=True):
        assert seg.start_s == pytest.approx(cyc.contact_start_s - t3, abs=0.04)
        assert seg.end_s == pytest.approx(cyc.contact_end_s - t3, abs=0.04)


# --- bad input ------------------------------------------------------------------------------


def _without(rec, **changes):
    return replace(rec, **changes)


def test_a_channel_without_taps_is_named() -> None:
    rec = simulated_recording(SETUP, TRIAL, SEED, end_taps=False)
    w = rec.wrench
    t = (w.stamp_ns - w.stamp_ns[0]) * 1e-9
    keep = t > 4.0  # the force stream starts after the taps
    cut = replace(w, receive_ns=w.receive_ns[keep], stamp_ns=w.stamp_ns[keep], seq=w.seq[keep],
                  force_n=w.force_n[keep], torque_nm=w.torque_nm[keep])
    # the remaining channels still agree on their taps; the force stream has none
    with pytest.raises(AlignmentError, match=r"channel ft: .*(taps|spaced).*force_z"):
        align(_without(rec, wrench=cut))


def test_taps_that_do_not_agree_are_refused() -> None:
    rec = simulated_recording(SETUP, TRIAL, SEED)
    other = simulated_recording(SETUP, TRIAL + 1, SEED)  # different tap spacing
    with pytest.raises(AlignmentError, match=r"channel tactile: no three taps spaced like"):
        align(_without(rec, tactile=other.tactile))


def test_a_missing_channel_is_named() -> None:
    rec = simulated_recording(SETUP, TRIAL, SEED, devices=("ft", "tactile", "kinect"))
    with pytest.raises(AlignmentError, match=r"channel mocap missing"):
        align(rec)


def test_a_session_without_a_kinect_aligns_the_other_three(tmp_path: Path) -> None:
    rec = simulated_recording(SETUP, TRIAL, SEED, devices=("ft", "mocap", "tactile"))
    aligned = align(rec)
    assert set(aligned.clocks) == {"ft", "mocap", "tactile"}
    assert "skeleton_m" not in aligned.streams
    assert [s.label for s in aligned.segments] == [
        c.label for c in make_demonstration(SETUP, TRIAL, SEED).cycles]
    path = tmp_path / "a.mcap"
    write_aligned(path, aligned, source_metadata=rec.metadata)
    assert "skeleton" not in read_aligned(path).series


def test_a_kinect_in_the_session_without_its_stream_is_named() -> None:
    rec = simulated_recording(SETUP, TRIAL, SEED)
    with pytest.raises(AlignmentError, match=r"channel kinect missing"):
        align(replace(rec, skeleton=None))  # the session lists a Kinect, the file has none


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="cutoff_hz"):
        AlignParams(cutoff_hz=80.0)


# --- files and the command line -------------------------------------------------------------


def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(pbdlab_cmd(*args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """One trial recorded for real: rig and recorder processes over Zenoh on loopback."""
    out = tmp_path_factory.mktemp("dataset")
    res = run("collect", "bottle", "--out", str(out), "--setups", "b1c3", "--trials", "1",
              "--seed", "3", "--speed", "max")
    assert res.returncode == 0, res.stderr
    return out


def test_recorded_trial_aligns_to_the_simulated_cycles(recorded: Path, tmp_path: Path) -> None:
    raw = recorded / "b1c3_t1.raw.mcap"
    out, report = tmp_path / "b1c3_t1.aligned.mcap", tmp_path / "report.json"
    res = run("align", str(raw), "--out", str(out), "--report", str(report))
    assert res.returncode == 0, res.stderr
    truth = read_recording(raw).metadata["sim_ground_truth"]
    cycles = json.loads(truth["cycles"])
    f = read_aligned(out)
    assert [s["label"] for s in f.segments] == [c["label"] for c in cycles]
    assert f.segments[0]["phase"] == "I" and {s["phase"] for s in f.segments[1:]} == {"II"}
    data = json.loads(report.read_text())
    assert set(data["channels"]) == {"ft", "mocap", "tactile", "kinect"}
    for c in data["channels"].values():
        assert len(c["pulse_times_s"]) == 6 and "offset_s" in c and "residual_s" in c
    assert f.alignment["filter"]["cutoff_hz"] == 10.0
    assert np.all(np.diff(f.t_s) == pytest.approx(0.01, abs=1e-6))
    # every channel's clock matches the simulator's to well under a millisecond (Kinect: 5)
    devices = json.loads(truth["devices"])
    taps = json.loads(truth["tap_times_s"])
    ref = data["reference"]

    def reading(d: str) -> float:
        return devices[d]["offset_s"] + taps[2] * (1 + devices[d]["drift_ppm"] * 1e-6)

    for name, c in data["channels"].items():
        tol = 5e-3 if name == "kinect" else 5e-4
        assert c["offset_s"] == pytest.approx(reading(name) - reading(ref), abs=tol), name


def test_aligned_file_passes_rerun_mcap_check(recorded: Path, tmp_path: Path) -> None:
    out = tmp_path / "a.mcap"
    assert run("align", str(recorded / "b1c3_t1.raw.mcap"), "--out", str(out)).returncode == 0
    res = run_rerun("mcap", "check", str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr


def test_dataset_folder_gets_an_index_of_every_segment(recorded: Path, tmp_path: Path) -> None:
    res = run("align", str(recorded), "--out", str(tmp_path / "aligned"))
    assert res.returncode == 0, res.stderr
    index = json.loads((tmp_path / "aligned" / "index.json").read_text())
    assert [f["session_id"] for f in index["files"]] == ["b1c3_t1"]
    assert index["segments"] and index["failed"] == []
    seg = index["segments"][0]
    assert {"setup", "trial", "cycle", "phase", "start_s", "end_s", "label"} <= set(seg)
    assert (seg["setup"], seg["trial"], seg["cycle"], seg["label"]) == ("b1c3", 1, 1, "b1c3_1")
    assert (tmp_path / "aligned" / "b1c3_t1.aligned.mcap").is_file()
    assert (tmp_path / "aligned" / "b1c3_t1.alignment.json").is_file()


def test_a_bad_file_in_a_dataset_is_listed_and_the_rest_aligned(recorded: Path,
                                                                 tmp_path: Path) -> None:
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    (mixed / "b1c3_t1.raw.mcap").write_bytes((recorded / "b1c3_t1.raw.mcap").read_bytes())
    (mixed / "b9c9_t1.raw.mcap").write_text("not a recording\n")
    res = run("align", str(mixed), "--out", str(tmp_path / "out"))
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "FAILED" in res.stdout and "b9c9_t1.raw.mcap" in res.stdout
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert [f["session_id"] for f in index["files"]] == ["b1c3_t1"]
    assert len(index["failed"]) == 1 and "not an MCAP file" in index["failed"][0]["error"]


def test_truncated_raw_file_is_aligned_from_what_it_holds(recorded: Path, tmp_path: Path) -> None:
    data = (recorded / "b1c3_t1.raw.mcap").read_bytes()
    cut = tmp_path / "cut.raw.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "cut.aligned.mcap"
    res = run("align", str(cut), "--out", str(out), "--report", str(tmp_path / "r.json"))
    assert res.returncode == 0, res.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["truncated_source"] is True
    assert 0 < len(report["segments"]) <= 6
    ref = report["channels"][report["reference"]]
    assert len(ref["pulse_times_s"]) == 3  # the cut took the reference's end taps
    for c in report["channels"].values():
        # A device whose stream the recorder filed early (publishers run at full speed in
        # their own processes) may still have its end taps; without the reference's there is
        # no drift from taps either way.
        assert len(c["pulse_times_s"]) in (3, 6)
        assert c["drift_ppm"] is None or c["method"] == "taps+trajectory"


def test_a_file_that_is_not_a_recording_is_one_line_error(tmp_path: Path) -> None:
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("hello\n")
    res = run("align", str(bogus), "--out", str(tmp_path / "x.mcap"))
    assert res.returncode == 2
    assert str(bogus) in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists()


def test_aligned_file_round_trips(sim_aligned, tmp_path: Path) -> None:
    rec, aligned, _ = sim_aligned
    path = tmp_path / "a.mcap"
    write_aligned(path, aligned, source_metadata=rec.metadata)
    f = read_aligned(path)
    np.testing.assert_allclose(f.t_s, aligned.t_s, atol=1e-9)
    np.testing.assert_allclose(f.object["torque_nm"], aligned.derived["torque_nm"])
    t, values, cols = f.series["wrench"]
    assert cols == ["fx", "fy", "fz", "tx", "ty", "tz"]
    assert len(t) == int(aligned.valid["wrench"].sum())  # gaps are not written
    assert f.alignment["channels"]["ft"]["pulse_times_s"] == list(
        aligned.clocks["ft"].pulses_s)
    assert f.metadata["session"]["setup"] == SETUP
