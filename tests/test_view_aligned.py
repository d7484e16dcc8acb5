"""Aligned file → Rerun: the common clock kept (negative before the last tap), cycles marked."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from dashboards.aligned import CAP_ANGLE, CLOCKS, CYCLES, GRIP_FORCE, SEGMENTS, TORQUE, TRIAL
from dashboards.view import ViewError, is_aligned, mcap_to_rrd
from recorder.align import align
from recorder.aligned_io import AlignedFile, read_aligned, write_aligned
from services.sim.recording import simulated_recording
from tests.conftest import call_cli
from tests.test_view import rerun_cli, rrd_views  # noqa: F401  # rerun_cli is a fixture

SETUP, TRIAL_NO, SEED = "b3c2", 1, 0


@dataclass(frozen=True)
class Converted:
    """An aligned file from the simulator, read back, and its .rrd."""

    mcap: Path
    data: AlignedFile
    rrd: Path


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> Converted:
    folder = tmp_path_factory.mktemp("aligned")
    rec = simulated_recording(SETUP, TRIAL_NO, SEED)
    path = folder / f"{SETUP}_t{TRIAL_NO}.aligned.mcap"
    write_aligned(path, align(rec), source_metadata=rec.metadata)
    rrd = folder / f"{SETUP}_t{TRIAL_NO}.aligned.rrd"
    summary = mcap_to_rrd(path, rrd)
    assert summary.kind == "aligned" and summary.rrd_path == rrd
    return Converted(mcap=path, data=read_aligned(path), rrd=rrd)


def ns(t_s: np.ndarray | float) -> np.ndarray:
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


def rrd_series(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(t ns, value) of one scalar series in an .rrd, sorted by t; clears left out."""
    times, values = [], []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        times.append(batch.column("t").cast("int64").to_numpy())
        values.append(np.concatenate(batch.column("Scalars:scalars").to_numpy(zero_copy_only=False)))
    assert times, f"{entity} holds no scalars"
    t, v = np.concatenate(times), np.concatenate(values)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def rrd_static(path: Path, entity: str, column: str) -> list[object]:
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            if column in batch.schema.names:
                return batch.column(column)[0].as_py()
    raise AssertionError(f"{entity} has no static {column}")


def rrd_text(path: Path, entity: str) -> tuple[np.ndarray, list[str]]:
    """(t ns, text) of a TextLog entity."""
    times, texts = [], []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            times.append(batch.column("t").cast("int64").to_numpy())
            texts += [row[0] for row in batch.column("TextLog:text").to_pylist()]
    return np.concatenate(times), texts


def test_aligned_rrd_verifies_and_holds_the_file_torque(
    converted: Converted, rerun_cli: Callable[..., subprocess.CompletedProcess[str]]  # noqa: F811
) -> None:
    verify = rerun_cli("rrd", "verify", str(converted.rrd))

    assert verify.returncode == 0, verify.stderr
    assert "1 file verified without error" in verify.stdout + verify.stderr
    t_ns, torque = rrd_series(converted.rrd, f"{TORQUE}/{TRIAL}")
    want = converted.data.object["torque_nm"]
    ok = np.isfinite(want)
    np.testing.assert_array_equal(torque, want[ok])
    np.testing.assert_array_equal(t_ns, ns(converted.data.t_s[ok]))
    reader = RrdReader(converted.rrd)
    assert [r.application_id for r in reader.recordings()] == ["pbdlab"]
    assert len(reader.blueprints()) == 1


def test_times_before_the_last_tap_stay_negative(converted: Converted) -> None:
    t_ns, _ = rrd_series(converted.rrd, f"{GRIP_FORCE}/{TRIAL}")

    assert converted.data.t_s[0] < -1.0  # the taps come before the cycles
    assert t_ns[0] == ns(converted.data.t_s[0]) < 0
    assert (t_ns < 0).sum() == (converted.data.t_s < -0.5e-9).sum()
    assert 0 in t_ns  # the last tap


def test_each_cycle_is_a_named_series_spanning_its_segment(converted: Converted) -> None:
    segments = converted.data.segments
    assert [s["label"] for s in segments] == [f"{SETUP}_{k}" for k in range(1, len(segments) + 1)]
    for root, field in ((TORQUE, "torque_nm"), (CAP_ANGLE, "cap_angle_rad"),
                        (GRIP_FORCE, "grip_force_n")):
        colors = set()
        for seg in segments:
            entity = f"{root}/{CYCLES}/{seg['label']}"
            t_ns, values = rrd_series(converted.rrd, entity)
            assert (t_ns[0], t_ns[-1]) == (ns(seg["start_s"]), ns(seg["end_s"])), entity
            inside = (ns(converted.data.t_s) >= t_ns[0]) & (ns(converted.data.t_s) <= t_ns[-1])
            want = converted.data.object[field][inside]
            np.testing.assert_array_equal(values, want[np.isfinite(want)])
            assert rrd_static(converted.rrd, entity, "SeriesLines:names") == [seg["label"]]
            colors.add(rrd_static(converted.rrd, entity, "SeriesLines:colors")[0])
        assert len(colors) == len(segments), root  # one colour per cycle
        trial_color = rrd_static(converted.rrd, f"{root}/{TRIAL}", "SeriesLines:colors")[0]
        assert trial_color not in colors


def test_a_source_gap_is_a_hole_in_the_plot_not_a_bridge(converted: Converted) -> None:
    angle = converted.data.object["cap_angle_rad"]
    gap = np.isnan(angle)
    assert gap.any()  # the simulated mocap drops frames
    first_of_run = np.flatnonzero(gap & ~np.concatenate([[False], gap[:-1]]))
    entity = f"{CAP_ANGLE}/{TRIAL}"

    cleared = [chunk.to_record_batch().column("t").cast("int64").to_numpy()
               for chunk in RrdReader(converted.rrd).stream()
               if chunk.entity_path == entity and not chunk.is_static
               and "Clear:is_recursive" in chunk.to_record_batch().schema.names]

    np.testing.assert_array_equal(np.concatenate(cleared), ns(converted.data.t_s[first_of_run]))
    t_ns, _ = rrd_series(converted.rrd, entity)
    assert not np.isin(ns(converted.data.t_s[gap]), t_ns).any()


def test_segments_and_clock_offsets_are_listed(converted: Converted) -> None:
    t_ns, rows = rrd_text(converted.rrd, SEGMENTS)

    segments = converted.data.segments
    np.testing.assert_array_equal(t_ns, ns(np.array([s["start_s"] for s in segments])))
    for seg, row in zip(segments, rows, strict=True):
        assert row.startswith(f"{seg['label']}  phase {seg['phase']} ")
        assert f"{seg['start_s']:+.3f} s → {seg['end_s']:+.3f} s" in row
    t_ns, rows = rrd_text(converted.rrd, CLOCKS)
    channels = converted.data.alignment["channels"]
    assert len(rows) == len(channels) and not t_ns.any()
    for (name, clock), row in zip(channels.items(), rows, strict=True):
        assert row.startswith(name) and f"offset {clock['offset_s']:+.6f} s" in row
    assert any("(reference)" in row for row in rows)


def test_rrd_embeds_the_aligned_blueprint(converted: Converted) -> None:
    views = rrd_views(converted.rrd).values()

    for root in (TORQUE, CAP_ANGLE, GRIP_FORCE):
        assert ("TimeSeries", root, ["$origin/**"]) in views
    assert ("TextLog", SEGMENTS, ["$origin/**"]) in views
    assert ("TextLog", CLOCKS, ["$origin/**"]) in views
    assert any(kind == "3D" for kind, _, _ in views)
    reader = RrdReader(converted.rrd)
    timelines = [chunk.to_record_batch().column("TimePanelBlueprint:timeline")[0].as_py()
                 for chunk in reader.stream(store=reader.blueprints()[0])
                 if chunk.entity_path == "/time_panel"]
    assert timelines == [["t"]]


def test_view_command_converts_an_aligned_file(converted: Converted, tmp_path: Path) -> None:
    out = tmp_path / "from_cli.rrd"

    res = call_cli("view", str(converted.mcap), "--out", str(out))

    assert res.returncode == 0, res.stderr
    assert "aligned layout" in res.stderr
    assert ("TimeSeries", TORQUE, ["$origin/**"]) in rrd_views(out).values()
    np.testing.assert_array_equal(rrd_series(out, f"{TORQUE}/{TRIAL}")[1],
                                  rrd_series(converted.rrd, f"{TORQUE}/{TRIAL}")[1])


def test_only_the_header_profile_makes_a_file_aligned(converted: Converted, tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")

    assert is_aligned(converted.mcap)
    assert not is_aligned(text) and not is_aligned(tmp_path / "missing.mcap")
    with pytest.raises(ViewError, match="notes.mcap.*not an MCAP"):  # the raw reader's error
        mcap_to_rrd(text, tmp_path / "x.rrd")


def test_torn_aligned_file_is_a_one_line_error(converted: Converted, tmp_path: Path) -> None:
    torn = tmp_path / "torn.aligned.mcap"
    data = converted.mcap.read_bytes()
    torn.write_bytes(data[: len(data) // 2])
    rrd = tmp_path / "torn.rrd"

    with pytest.raises(ViewError, match="torn.aligned.mcap") as err:
        mcap_to_rrd(torn, rrd)

    assert "\n" not in str(err.value)
    assert not rrd.exists() and not list(tmp_path.glob(".*.partial"))


def test_another_rig_is_refused(converted: Converted, tmp_path: Path) -> None:
    with pytest.raises(ViewError, match=r"aligned.mcap.*'bench1', not 'bench9'"):
        mcap_to_rrd(converted.mcap, tmp_path / "x.rrd", rig="bench9")
