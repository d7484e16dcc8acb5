"""pbdlab run bottle: the learnt MOSAIC modules open bottles on the pybullet robot."""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from services.controller.bottle import RunConfig, run_bottle
from services.controller.bottle_run import RunRequest, run_request
from services.sim.bottle.world import BottleWorld, WorldConfig
from services.trainer.bottle import load_bottle_model
from services.transport import TransportConfig, free_loopback_endpoint
from tests.conftest import Procs, TrainedMosaic, call_cli, last_line, pbdlab_cmd, run_cli


def _request(t: TrainedMosaic, bottle: str, **kw: object) -> RunRequest:
    # a private loopback port: no other test's recorder hears this run
    transport = TransportConfig(listen=(free_loopback_endpoint(),))
    return RunRequest(model=t.model, bottle=bottle, transport=transport, **kw)  # type: ignore[arg-type]


def _most(dominant: list[str]) -> str:
    return Counter(dominant).most_common(1)[0][0]


def test_b1_opens_with_the_module_of_cluster_3_dominant(b1_run: Any) -> None:
    result = b1_run
    assert result.opened and not result.outside
    assert _most(result.dominant_modules) == "cluster3"
    assert 0.6 < result.peak_torque < 0.75  # b1 breaks away at 0.65 N·m
    assert all(c.ended == "turned" for c in result.cycles)


def test_loose_b4_opens_with_the_module_of_cluster_2_dominant(
        trained_mosaic: TrainedMosaic) -> None:
    result = run_request(_request(trained_mosaic, "b4"))
    assert result.opened
    assert _most(result.dominant_modules) == "cluster2"
    assert result.peak_torque == pytest.approx(1.5, abs=0.1)  # kinetic + re-stuck honey


def test_tight_b4_opens_past_every_demonstrated_seal(trained_mosaic: TrainedMosaic) -> None:
    # The session model's b4c3 demonstrations broke their seals at 3.2–3.5 N·m; the robot's
    # b4 holds until 3.5. The modules push as far as their demonstrations held a stuck cap,
    # the compensation integrates the lag past that.
    result = run_request(_request(trained_mosaic, "b4", tight=True))
    assert result.opened and not result.outside
    assert result.cycles[0].dominant == "cluster1" and result.cycles[0].ended == "turned"
    assert _most(result.dominant_modules) == "cluster2"
    assert 3.4 < result.peak_torque < 3.7  # a reading at 100 Hz of a seal that broke at 3.5


def _alternation_nm(world: BottleWorld, ctl: Any, cfg: RunConfig) -> tuple[Any, float]:
    """A run and the 90th percentile of |τ_t − (τ_{t−1} + τ_{t+1}) / 2| over the first turn's
    torque commands, N·m: a 50 Hz alternation of the command."""
    commands: list[float] = []

    def on_tick(_t: float, _r: Any, command: tuple[float, float], *_: Any) -> None:
        commands.append(command[0])

    result = run_bottle(world, ctl, cfg, bottle=world.config.bottle, on_tick=on_tick)
    c = np.asarray(commands[:result.cycles[0].ticks])
    return result, float(np.quantile(np.abs(c[1:-1] - 0.5 * (c[:-2] + c[2:])), 0.9))


def test_the_commands_follow_the_cap_without_a_50_hz_alternation(
        trained_mosaic: TrainedMosaic) -> None:
    # With a_{t-1} taken from the reading before last (the command of two ticks ago), even and
    # odd ticks were two loops with nothing coupling them: this model's one-GMM baseline
    # chattered on b6 (0.45 N·m a tick, median) until it was outside, and its modules opened
    # the tight b4 only through the swing of that chatter.
    model = load_bottle_model(trained_mosaic.model)
    cfg = RunConfig.of(model, max_cycles=4)
    for bottle, single in (("b6", True), ("b4", False)):
        with BottleWorld(WorldConfig(bottle)) as world:
            result, alternation = _alternation_nm(world, model.fresh(single=single), cfg)
        assert result.opened and not result.outside
        assert alternation < 0.05


def _run_b1(trained_mosaic: TrainedMosaic, **world: float) -> Any:
    """The shared model's run on b1 in a world changed by ``world`` (WorldConfig fields)."""
    model = load_bottle_model(trained_mosaic.model)
    with BottleWorld(WorldConfig("b1", **world)) as w:  # type: ignore[arg-type]
        return run_bottle(w, model.fresh(), RunConfig.of(model), bottle="b1")


def test_a_glued_cap_is_outside_what_it_learnt(trained_mosaic: TrainedMosaic) -> None:
    # Ten times b1's friction (6.5 N·m to break): the modules push as far as any
    # demonstration held a stuck cap, the compensation its whole 1 N·m more, the hand's limit
    # (4.5 N·m) bounds it, and the cap has not moved.
    result = _run_b1(trained_mosaic, friction_scale=10.0)
    assert result.outside and not result.opened
    (cycle,) = result.cycles
    assert cycle.ended == "outside" and abs(cycle.cap_turned_rad) < 0.01
    assert cycle.peak_torque_nm > 4.4 and cycle.ticks < 500  # before the turn's 6 s


def test_a_cap_without_a_thread_is_outside_what_it_learnt(
        trained_mosaic: TrainedMosaic) -> None:
    # No friction: the cap spins with the torque the hand feels near zero, unlike any
    # demonstration, where turning took the thread's friction. Before this stop the robot
    # spun it 2 rad a turn and reported it open after two turns.
    result = _run_b1(trained_mosaic, friction_scale=0.0)
    assert result.outside and not result.opened
    (cycle,) = result.cycles
    assert cycle.ended == "outside" and cycle.ticks <= 30 and cycle.cap_turned_rad < 0.6
    assert cycle.peak_torque_nm < 0.1


def test_a_cap_whose_thread_comes_undone_early_is_lifted_not_reported_outside(
        trained_mosaic: TrainedMosaic) -> None:
    # A thread of 2.1 rad comes undone early in the second turn; the cap then spins freely,
    # as one without a thread does, and the controller stops. LIFTCAP tells the two apart.
    result = _run_b1(trained_mosaic, thread_rad=2.1)
    assert result.opened and not result.outside
    assert len(result.cycles) < 4 and result.cycles[-1].ended == "outside"


def test_cli_prints_json_records_the_run_and_writes_rerun(trained_mosaic: TrainedMosaic,
                                                          tmp_path: Path) -> None:
    out, rrd = tmp_path / "run.mcap", tmp_path / "run.rrd"
    res = run_cli("run", "bottle", "--model", str(trained_mosaic.model), "--bottle", "b5",
                  "--json", "--out", str(out), "--rrd", str(rrd),
                  "--listen", free_loopback_endpoint(), timeout=300)
    assert res.returncode == 0, res.stderr
    result = json.loads(res.stdout)
    assert set(result) >= {"opened", "cycles", "peak_torque", "dominant_modules"}
    assert result["opened"] and len(result["dominant_modules"]) == result["cycles"]
    ticks = sum(c["ticks"] for c in result["per_cycle"])
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {c.topic: summary.statistics.channel_message_counts[c.id]
                  for c in summary.channels.values()}
        meta = {m.name for m in reader.iter_metadata()}
    for stream in ("robot/state", "robot/command", "ft/wrench", "robot/mosaic"):
        assert counts[f"pbd/robot1/{stream}"] == ticks
    assert {"session", "device/robot", "recording_stats"} <= meta
    _replays_to_the_recorded_commands(out, trained_mosaic.model, ticks)
    assert rrd.stat().st_size > 10_000
    verify = shutil.which("rerun")
    if verify:
        import subprocess

        assert subprocess.run([verify, "rrd", "verify", str(rrd)], capture_output=True,
                              timeout=120).returncode == 0


def _replays_to_the_recorded_commands(run: Path, model: Path, ticks: int) -> None:
    """The recorded states through a fresh controller of the same model give the recorded
    commands and responsibilities exactly; a changed model departs, and says where."""
    import dataclasses

    from services.controller.replay import replay_run

    same = replay_run(run, model)
    assert len(same.t_s) == ticks and same.turn.max() == same.turn[-1] >= 1
    assert same.first_divergence(0.0) is None
    assert same.max_command_error == 0.0 and same.max_responsibility_error == 0.0
    loaded = load_bottle_model(model)
    changed = replay_run(run, dataclasses.replace(loaded, grip_per_torque=loaded.grip_per_torque
                                                  + 0.5))
    first = changed.first_divergence(1e-9)
    assert first is not None and changed.max_command_error > 1e-6
    assert np.all(changed.command[:first] == same.command[:first])


@pytest.mark.parametrize("damage", ["missing", "version", "tampered"])
def test_a_damaged_model_folder_is_refused_naming_the_file(trained_mosaic: TrainedMosaic,
                                                           tmp_path: Path, damage: str) -> None:
    model = tmp_path / "model"
    shutil.copytree(trained_mosaic.model, model)
    if damage == "missing":
        (model / "arrays.npz").unlink()
        needle = "arrays.npz: missing"
    elif damage == "version":
        manifest = json.loads((model / "manifest.json").read_text())
        manifest["version"] = 99
        (model / "manifest.json").write_text(json.dumps(manifest))
        needle = "manifest.json: format version 99"
    else:
        with np.load(model / "arrays.npz", allow_pickle=False) as z:
            arrays = dict(z)
        arrays["mosaic.m0.forward.means"] = arrays["mosaic.m0.forward.means"] + 0.1
        np.savez(model / "arrays.npz", **arrays)
        needle = "arrays.npz: sha256 differs"
    res = call_cli("run", "bottle", "--model", str(model), "--bottle", "b1")
    assert res.returncode == 2
    assert needle in last_line(res.stderr) and "Traceback" not in res.stderr


def test_pbdlab_record_records_a_run_like_any_sensor(trained_mosaic: TrainedMosaic,
                                                     tmp_path: Path, procs: Procs) -> None:
    import subprocess
    import time

    hub = free_loopback_endpoint()
    out = tmp_path / "recorded.mcap"
    rec = procs.start(pbdlab_cmd("record", "--out", str(out), "--until-stop", "--quiet",
                                 "--listen", hub), stderr=subprocess.PIPE)
    time.sleep(1.0)  # the recorder's subscriber is declared
    res = run_cli("run", "bottle", "--model", str(trained_mosaic.model), "--bottle", "b1",
                  "--json", "--connect", hub, timeout=300)
    assert res.returncode == 0, res.stderr
    assert rec.wait(timeout=60) == 0
    ticks = sum(c["ticks"] for c in json.loads(res.stdout)["per_cycle"])
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {c.topic: summary.statistics.channel_message_counts[c.id]
              for c in summary.channels.values()}
    assert counts["pbd/robot1/robot/state"] == ticks
    assert counts["pbd/robot1/robot/mosaic"] == ticks
