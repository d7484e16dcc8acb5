"""Tap-synchronised alignment: synthetic streams with known clocks, and a real recorded trial."""

from __future__ import annotations

import json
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
from services.sim.bottle.demonstration import make_bottle_demonstration
from services.sim.devices import DEVICE_SPECS, DeviceClock, device_clock
from services.sim.recording import simulated_recording
from tests.conftest import CliResult, call_cli, record_trials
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
    return rec, align(rec), make_bottle_demonstration(SETUP, TRIAL, SEED)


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
    demo = make_bottle_demonstration(SETUP, TRIAL, SEED)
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
    demo = make_bottle_demonstration(SETUP, TRIAL, SEED)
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
    demo = make_bottle_demonstration("b3c4", 2, 0)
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
        c.label for c in make_bottle_demonstration(SETUP, TRIAL, SEED).cycles]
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


def run(*args: str) -> CliResult:
    """``pbdlab ARGS`` in this process (one worker: no fork of a process holding zenoh)."""
    if args and args[0] == "align":
        args = (*args, "--jobs", "1")
    return call_cli(*args)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """One trial recorded for real: the rig's devices and the recorder over zenoh on
    loopback."""
    out = tmp_path_factory.mktemp("dataset")
    record_trials(out, ["b1c3"], [1], seed=3)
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


MARGIN_S = 1.0  # a pulse is fitted on the samples around it: at most 0.3 s wide


def _holds_end_taps(rec, truth: dict[str, str]) -> dict[str, bool | None]:
    """Per channel: whether its streams (in ``rec``) run past its end taps on its own clock
    (True), stop before them (False), or stop among them (None)."""
    devices = json.loads(truth["devices"])
    ends = json.loads(truth["end_tap_times_s"])
    anchor = int(truth["anchor_unix_ns"])
    streams = {"ft": [rec.wrench], "mocap": list(rec.poses.values()), "tactile": [rec.tactile],
               "kinect": [rec.skeleton]}
    out: dict[str, bool | None] = {}
    for name, ss in streams.items():
        d = devices[name]
        first, last = (d["offset_s"] + t * (1 + d["drift_ppm"] * 1e-6) for t in (ends[0], ends[-1]))
        held = [(s.stamp_ns[-1] - anchor) * 1e-9 if s is not None and len(s.stamp_ns) else
                -np.inf for s in ss]
        out[name] = (True if min(held) > last + MARGIN_S else
                     False if max(held) < first - MARGIN_S else None)
    return out


def _in_stream_order(src: Path, dst: Path) -> None:
    """``src`` rewritten with every stream's messages interleaved by their progress through
    the stream, not by arrival: the recorder files streams as the devices' processes publish
    them, so where a byte cut falls in each stream would depend on that order."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with src.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        f.seek(0)
        items = list(make_reader(f).iter_messages(log_time_order=False))
    counts: dict[int, int] = {}
    for _, ch, _ in items:
        counts[ch.id] = counts.get(ch.id, 0) + 1
    seen: dict[int, int] = {}
    keyed = []
    for schema, ch, msg in items:
        k = seen.get(ch.id, 0)
        seen[ch.id] = k + 1
        keyed.append((k / counts[ch.id], ch.topic, k, schema, ch, msg))
    keyed.sort(key=lambda x: x[:3])
    with dst.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=64 * 1024)
        w.start(profile=header.profile, library=header.library)
        for name, data in metadata:  # the session's records lead, as the recorder writes them
            if name != "recording_stats":
                w.add_metadata(name, data)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for _, _, _, schema, ch, msg in keyed:
            if ch.id not in channels:
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding,
                                                           schema.data)
                channels[ch.id] = w.register_channel(
                    ch.topic, ch.message_encoding,
                    schemas[schema.id] if schema is not None else 0, dict(ch.metadata))
            w.add_message(channels[ch.id], msg.log_time, msg.data, msg.publish_time,
                          msg.sequence)
        for name, data in metadata:
            if name == "recording_stats":
                w.add_metadata(name, data)
        w.finish()


def test_truncated_raw_file_is_aligned_from_what_it_holds(recorded: Path, tmp_path: Path) -> None:
    raw = tmp_path / "ordered.raw.mcap"
    _in_stream_order(recorded / "b1c3_t1.raw.mcap", raw)
    data = raw.read_bytes()
    whole = read_recording(raw)
    truth = whole.metadata["sim_ground_truth"]
    ref = align(whole).reference  # chosen on the start taps, which every cut below keeps
    # Where a byte cut falls in each stream depends on the order the recorder filed them
    # (the devices publish at full speed, each on its own): take the first cut that leaves
    # every stream clearly before or after its end taps, preferring one that takes the
    # reference's, and work out from what the cut file holds what the aligner must find.
    cut = tmp_path / "cut.raw.mcap"
    clean: list[tuple[float, dict[str, bool | None]]] = []
    for fraction in (0.6, 0.5, 0.7, 0.4, 0.8, 0.3, 0.9):
        cut.write_bytes(data[: int(len(data) * fraction)])
        holds = _holds_end_taps(read_recording(cut), truth)
        if None not in holds.values():
            clean.append((fraction, holds))
            if not holds[ref]:
                break
    assert clean, "every cut falls among some stream's end taps"
    fraction, holds = next(((f, h) for f, h in clean if not h[ref]), clean[0])
    cut.write_bytes(data[: int(len(data) * fraction)])
    out = tmp_path / "cut.aligned.mcap"
    res = run("align", str(cut), "--out", str(out), "--report", str(tmp_path / "r.json"))
    assert res.returncode == 0, res.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["truncated_source"] is True
    assert report["reference"] == ref
    assert 0 < len(report["segments"]) <= 6
    for name, c in report["channels"].items():
        # end taps count where the reference and the channel both still hold theirs
        want = 6 if holds[ref] and holds[name] else 3
        assert len(c["pulse_times_s"]) == want, (name, fraction, holds)
        if want == 3:  # no drift from taps without a second triple
            assert c["drift_ppm"] is None or c["method"] == "taps+trajectory", name
    # every cycle the cut left whole is cut out, and none past what the file holds
    cut_rec = read_recording(cut)
    t3 = json.loads(truth["tap_times_s"])[2]
    devices = json.loads(truth["devices"])
    anchor = int(truth["anchor_unix_ns"])
    held_s = min((s.stamp_ns[-1] - anchor) * 1e-9 - devices[n]["offset_s"] for n, s in (
        ("ft", cut_rec.wrench), ("tactile", cut_rec.tactile))) - t3  # ~ppm drift: < 1 ms
    cycles = json.loads(truth["cycles"])
    whole_cycles = [c["label"] for c in cycles if c["contact_end_s"] - t3 < held_s - MARGIN_S]
    labels = [s["label"] for s in report["segments"]]
    assert labels[: len(whole_cycles)] == whole_cycles, (labels, held_s)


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
