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


def test_one_gmm_baseline_stops_on_the_glass_bottle_it_cannot_explain(
        trained_mosaic: TrainedMosaic) -> None:
    modular = run_request(_request(trained_mosaic, "b6"))
    single = run_request(_request(trained_mosaic, "b6", single=True))
    assert modular.opened and not modular.outside
    assert single.outside and not single.opened
    assert single.module_names == ["single"]


def test_a_glued_cap_is_never_reported_open(trained_mosaic: TrainedMosaic) -> None:
    model = load_bottle_model(trained_mosaic.model)
    cfg = RunConfig.of(model, min_cycles=1, max_cycles=2, max_turn_s=2.0)
    with BottleWorld(WorldConfig("b1", friction_scale=10.0)) as world:
        result = run_bottle(world, model.fresh(), cfg, bottle="b1")
    assert not result.opened
    # it pushes until the turn times out, or stops when what it feels leaves what it learnt
    assert result.cycles and all(c.ended in ("timeout", "outside") for c in result.cycles)
    assert all(c.cap_turned_rad < 0.05 for c in result.cycles)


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
