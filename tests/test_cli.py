"""The pbdlab command line as a user meets it: help, errors, collect and demo."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.conftest import REPO, pbdlab_cmd

COMMANDS = [[], ["demo"], ["sensors"], ["sensors", "rig"], ["sensors", "ft"],
            ["sensors", "mocap"], ["sensors", "tactile"], ["sensors", "kinect"], ["record"],
            ["recover"], ["collect"], ["collect", "bottle"], ["align"], ["view"], ["train"],
            ["train", "bottle"], ["train", "grasp"], ["run"], ["run", "bottle"], ["sim"],
            ["sim", "grasps"], ["plan"], ["plan", "grasp"], ["bench"], ["bench", "grasp"],
            ["collect", "boxes"], ["train", "boxes"], ["boxes"], ["boxes", "generate"],
            ["boxes", "recognize"], ["boxes", "command"], ["boxes", "effects"],
            ["boxes", "coefficient"], ["run", "boxes"]]


def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(pbdlab_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, start_new_session=True)


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c) or "pbdlab")
def test_every_command_has_help(cmd):
    res = run(*cmd, "--help")
    assert res.returncode == 0, res.stderr
    assert "usage: pbdlab" in res.stdout


@pytest.mark.parametrize(("args", "needle"), [
    (["sensors", "rig", "--setup", "b9c9", "--speed", "max"], "b9c9"),
    (["recover", "/nonexistent/x.mcap", "--out", "/tmp/y.mcap"], "/nonexistent/x.mcap"),
    (["collect", "bottle", "--out", "/tmp/pbdlab-x", "--setups", "b1c3,zz"], "zz"),
    (["collect", "boxes", "--out", "/tmp/pbdlab-x", "--setups", "box_huge"], "box_huge"),
    (["sensors", "rig", "--setup", "box_small", "--devices", "ft"], "watched only by kinect"),
    (["train", "boxes", "/nonexistent/boxes", "--out", "/tmp/pbdlab-m"], "/nonexistent/boxes"),
    (["boxes", "generate", "--model", "/nonexistent/m", "--mix", "small=1"], "/nonexistent/m"),
    (["view", "/nonexistent/y.mcap", "--out", "/tmp/y.rrd"], "/nonexistent/y.mcap"),
    (["align", "/nonexistent/z.raw.mcap", "--out", "/tmp/z.mcap"], "/nonexistent/z.raw.mcap"),
    (["align", "/nonexistent/z.raw.mcap", "--out", "/tmp/z.mcap", "--cutoff-hz", "70"],
     "cutoff_hz"),
])
def test_bad_input_is_one_line_naming_what_was_wrong(args, needle):
    res = run(*args, timeout=60)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert needle in last and "error" in last


def test_recover_refuses_a_file_that_is_not_mcap(tmp_path):
    bad = tmp_path / "notes.txt"
    bad.write_text("hello, not a recording\n")
    res = run("recover", str(bad), "--out", str(tmp_path / "x.mcap"), timeout=60)
    assert res.returncode == 2 and "not an MCAP file" in res.stderr and str(bad) in res.stderr


def test_collect_writes_one_raw_file_per_trial_with_nothing_lost(tmp_path):
    res = run("collect", "bottle", "--out", str(tmp_path), "--setups", "b1c3",
              "--trials", "2", "--speed", "max")
    assert res.returncode == 0, res.stderr
    files = sorted(p.name for p in tmp_path.glob("*.raw.mcap"))
    assert files == ["b1c3_t1.raw.mcap", "b1c3_t2.raw.mcap"]
    assert "nothing lost" in res.stdout and "MISSING" not in res.stdout
    with open(tmp_path / "b1c3_t2.raw.mcap", "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["session"]["session_id"] == "b1c3_t2"
    assert json.loads(meta["recording_stats"]["missing"]) == {}


def test_demo_records_learns_and_opens_a_novel_bottle(tmp_path):
    res = run("demo", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "b3c2_t1.raw.mcap").exists()
    rrd = tmp_path / "b3c2_t1.rrd"
    assert rrd.stat().st_size > 10_000
    assert "nothing lost" in res.stdout and str(rrd) in res.stdout
    # the second half: a reduced dataset learnt, and a bottle no demonstration used opened
    assert "REDUCED dataset" in res.stdout and "3 clusters" in res.stdout
    assert "b6: the cap came off" in res.stdout
    assert (tmp_path / "model" / "manifest.json").exists()
    assert (tmp_path / "robot_b6.rrd").stat().st_size > 10_000
    # grasps planned and executed for a familiar and a novel object, small models said so
    assert "SMALL models trained now" in res.stdout
    assert "cylinder: force closure" in res.stdout and "novel spray flask" in res.stdout
    # a box size no demonstration used, lifted with the inferred mixture
    assert "never demonstrated" in res.stdout and "the robot lifted and held it" in res.stdout
    assert (tmp_path / "robot_box.rrd").stat().st_size > 10_000


def test_record_cli_prints_gaps_at_exit(tmp_path, endpoint):
    rec = subprocess.Popen(pbdlab_cmd("record", "--out", str(tmp_path / "r.mcap"),
                                      "--until-stop", "--listen", endpoint),
                           stderr=subprocess.PIPE, text=True, cwd=REPO,
                           start_new_session=True)
    try:
        rig = run("sensors", "rig", "--setup", "b2c3", "--speed", "max", "--connect", endpoint,
                  "--wait-subscribers", "30")
        assert rig.returncode == 0, rig.stderr
        _, err = rec.communicate(timeout=60)
    finally:
        rec.kill()
    assert rec.returncode == 0
    assert "pbd/bench1/ft/wrench" in err and "gaps" in err
    assert "every sample the publishers announced is in the file" in err
    assert Path(tmp_path / "r.mcap").stat().st_size > 100_000


def test_endpoint_in_use_is_a_one_line_error(hub, endpoint, tmp_path):
    res = run("record", "--out", str(tmp_path / "r.mcap"), "--listen", endpoint,
              "--duration", "1", timeout=60)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert endpoint in last and "cannot open a zenoh session" in last
