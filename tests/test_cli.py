"""The pbdlab command line as a user meets it: help, errors, collect and demo."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tests.conftest import REPO, call_cli, pbdlab_cmd, record_trials

COMMANDS = [[], ["demo"], ["sensors"], ["sensors", "rig"], ["sensors", "ft"],
            ["sensors", "mocap"], ["sensors", "tactile"], ["sensors", "kinect"], ["record"],
            ["recover"], ["collect"], ["collect", "bottle"], ["align"], ["view"], ["train"],
            ["train", "bottle"], ["train", "grasp"], ["run"], ["run", "bottle"], ["sim"],
            ["sim", "grasps"], ["plan"], ["plan", "grasp"], ["bench"], ["bench", "grasp"],
            ["collect", "boxes"], ["train", "boxes"], ["boxes"], ["boxes", "generate"],
            ["boxes", "recognize"], ["boxes", "command"], ["boxes", "effects"],
            ["boxes", "coefficient"], ["run", "boxes"], ["serve"], ["replay"], ["regress"],
            ["regress", "record"], ["regress", "check"], ["live"]]


def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(pbdlab_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, start_new_session=True)


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c) or "pbdlab")
def test_every_command_has_help(cmd):
    res = call_cli(*cmd, "--help")
    assert res.returncode == 0, res.stderr
    assert "usage: pbdlab" in res.stdout


def test_help_runs_as_a_user_runs_it():
    res = run("--help", timeout=120)
    assert res.returncode == 0 and "usage: pbdlab" in res.stdout


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Files and folders a user might wrongly pass: empty, not MCAP, wrong-kind and
    tampered model folders, a folder with no recordings."""
    from services.trainer.artifact import write_artifact
    from services.trainer.grasp import GRASP_VERSION

    root = tmp_path_factory.mktemp("bad")
    empty = root / "empty.mcap"
    empty.write_bytes(b"")
    text = root / "notes.raw.mcap"
    text.write_text("hello, not a recording\n")
    nothing = root / "nothing"
    nothing.mkdir()
    (nothing / "readme.txt").write_text("no model here\n")
    bottle_kind = write_artifact(root / "bottle_model", kind="bottle", version=1,
                                 arrays={"x": np.zeros(3)}, info={})
    tampered = write_artifact(root / "tampered", kind="grasp", version=GRASP_VERSION,
                              arrays={"x": np.zeros(3)},
                              info={"object": {}, "hand_urdf_sha256": "0" * 64})
    with open(tampered / "arrays.npz", "r+b") as f:
        f.seek(-30, 2)
        f.write(b"\x00" * 8)
    effects = root / "effects.csv"
    effects.write_text("small,big,effect\n1,0,abc\n")
    objects = root / "object.json"
    objects.write_text('{"primitives": [{"name": "box1", "size": [-1, 2, 3]}]}')
    raw = record_trials(root / "raw", ["box_small"], [1], devices=("kinect",))[0]  # a real one
    return {"raw": raw, "empty": empty, "text": text, "nothing": nothing,
            "bottle_kind": bottle_kind, "tampered": tampered, "effects": effects,
            "object": objects, "root": root}


POSE = "0.1,0,0,1,0,0,0"
# (arguments with {placeholders} for bad_files, text the one error line must contain)
BAD_INPUT = [
    (["sensors", "rig", "--setup", "b9c9"], "b9c9"),
    (["sensors", "rig", "--setup", "b1c3", "--speed", "nan"], "--speed"),
    (["sensors", "rig", "--setup", "b1c3", "--speed", "-2"], "--speed"),
    (["sensors", "rig", "--setup", "b1c3", "--trial", "0"], "--trial"),
    (["sensors", "rig", "--setup", "b1c3", "--devices", "sonar"], "sonar"),
    (["sensors", "rig", "--setup", "box_small", "--devices", "ft"], "watched only by kinect"),
    (["sensors", "ft", "--sessions", "-1"], "--sessions"),
    (["record", "--out", "{root}/x.mcap", "--duration", "nan"], "--duration"),
    (["record", "--out", "{root}", "--duration", "1"], "is a folder"),
    (["recover", "/nonexistent/x.mcap", "--out", "{root}/y.mcap"], "/nonexistent/x.mcap"),
    (["recover", "{empty}", "--out", "{root}/y.mcap"], "empty.mcap"),
    (["recover", "{text}", "--out", "{root}/y.mcap"], "not an MCAP file"),
    (["collect", "bottle", "--out", "{root}/c", "--setups", "b1c3,zz"], "zz"),
    (["collect", "bottle", "--out", "{root}/c", "--trials", "0"], "--trials"),
    (["collect", "bottle", "--out", "{root}/c", "--setups", "box_small"], "bottle setups"),
    (["collect", "boxes", "--out", "{root}/c", "--setups", "box_huge"], "box_huge"),
    (["align", "/nonexistent/z.raw.mcap", "--out", "{root}/z.mcap"], "/nonexistent/z.raw.mcap"),
    (["align", "{text}", "--out", "{root}/z.mcap"], "notes.raw.mcap"),
    (["align", "{empty}", "--out", "{root}/z.mcap"], "empty.mcap"),
    (["align", "{nothing}", "--out", "{root}/al"], "no raw recordings"),
    (["align", "{text}", "--out", "{root}/z.mcap", "--cutoff-hz", "70"], "--cutoff-hz"),
    (["align", "{text}", "--out", "{root}/z.mcap", "--cutoff-hz", "nan"], "--cutoff-hz"),
    (["align", "{text}", "--out", "{root}/z.mcap", "--filter-order", "0"], "--filter-order"),
    (["align", "{text}", "--out", "{root}/z.mcap", "--jobs", "0"], "--jobs"),
    (["view", "/nonexistent/y.mcap", "--out", "{root}/y.rrd"], "/nonexistent/y.mcap"),
    (["view", "{text}", "--out", "{root}/y.rrd"], "notes.raw.mcap"),
    (["view", "{text}", "--web-port", "99999"], "--web-port"),
    (["view", "{raw}", "--out", "/nonexistent/dir/x.rrd"], "no folder /nonexistent/dir"),
    (["train", "bottle", "/nonexistent/al", "--out", "{root}/m"], "/nonexistent/al"),
    (["train", "bottle", "{nothing}", "--out", "{root}/m"], "nothing"),
    (["train", "bottle", "{nothing}", "--out", "{root}/m", "--cycles", "0"], "--cycles"),
    (["train", "bottle", "{nothing}", "--out", "{root}/m", "--margin", "nan"], "--margin"),
    (["train", "bottle", "{nothing}", "--out", "{root}/m", "--max-gap-s", "-1"], "--max-gap-s"),
    (["train", "grasp", "--data", "/nonexistent/g", "--out", "{root}/m"], "/nonexistent/g"),
    (["train", "grasp", "--data", "{nothing}", "--out", "{root}/m"], "nothing"),
    (["train", "grasp", "--data", "{nothing}", "--out", "{root}/m", "--components", "0"],
     "--components"),
    (["train", "grasp", "--data", "{nothing}", "--out", "{root}/m", "--sigma", "0"], "--sigma"),
    (["train", "boxes", "/nonexistent/boxes", "--out", "{root}/m"], "/nonexistent/boxes"),
    (["train", "boxes", "{nothing}", "--out", "{root}/m"], "no *.raw.mcap"),
    (["train", "boxes", "{nothing}", "--out", "{root}/m", "--states", "1"], "--states"),
    (["train", "boxes", "{nothing}", "--out", "{root}/m", "--states", "many"], "--states"),
    (["run", "bottle", "--model", "/nonexistent/m", "--bottle", "b1"], "/nonexistent/m"),
    (["run", "bottle", "--model", "{nothing}", "--bottle", "b1"], "manifest.json"),
    (["run", "bottle", "--model", "{tampered}", "--bottle", "b1"], "a grasp model"),
    (["run", "bottle", "--model", "{bottle_kind}", "--bottle", "b9"], "--bottle"),
    (["run", "bottle", "--model", "{bottle_kind}", "--bottle", "b1", "--max-cycles", "0"],
     "--max-cycles"),
    (["run", "boxes", "--model", "{bottle_kind}", "--size", "0.3"], "a bottle model"),
    (["run", "boxes", "--model", "{bottle_kind}", "--size", "nan"], "--size"),
    (["run", "boxes", "--model", "{bottle_kind}", "--height", "-1"], "--height"),
    (["sim", "grasps", "--object", "banana", "--out", "{root}/g"], "banana"),
    (["sim", "grasps", "--superquadric", "1,2", "--out", "{root}/g"], "superquadric"),
    (["sim", "grasps", "--superquadric", "a,b,c,d,e", "--out", "{root}/g"], "superquadric"),
    (["sim", "grasps", "--object", "cylinder", "--out", "{root}/g", "--n", "0"], "--n"),
    (["sim", "grasps", "--compound", "/nonexistent/o.json", "--out", "{root}/g"],
     "/nonexistent/o.json"),
    (["plan", "grasp", "--model", "{tampered}", "--pose", POSE], "sha256"),
    (["plan", "grasp", "--model", "{bottle_kind}", "--pose", POSE], "a bottle model"),
    (["plan", "grasp", "--model", "{nothing}", "--pose", POSE], "manifest.json"),
    (["plan", "grasp", "--model", "{bottle_kind}", "--pose", "nan,0,0,1,0,0,0"], "not finite"),
    (["plan", "grasp", "--model", "{bottle_kind}", "--pose", "0,0,0,0,0,0,0"], "norm"),
    (["plan", "grasp", "--model", "{bottle_kind}", "--pose", "1,2"], "7 numbers"),
    (["plan", "grasp", "--object", "{object}", "--pose", POSE], "primitives"),
    (["plan", "grasp", "--object", "{object}", "--primitives", "{nothing}", "--pose", POSE],
     "object.json"),
    (["bench", "grasp", "--model", "{bottle_kind}", "--queries", "0"], "--queries"),
    (["bench", "grasp", "--model", "{bottle_kind}", "--sigma", "nan"], "--sigma"),
    (["bench", "grasp", "--model", "{bottle_kind}", "--approach-cm", "30"], "--approach-cm"),
    (["bench", "grasp", "--model", "{bottle_kind}"], "a bottle model"),
    (["boxes", "generate", "--model", "/nonexistent/m", "--mix", "small=1"], "/nonexistent/m"),
    (["boxes", "generate", "--model", "{bottle_kind}", "--mix", "small=1"], "a bottle model"),
    (["boxes", "recognize", "--model", "{tampered}", "{text}"], "a grasp model"),
    (["boxes", "effects", "--model", "{nothing}", "--pair", "small,big", "--out",
      "{root}/e.csv"], "manifest.json"),
    (["boxes", "coefficient", "--effects", "/nonexistent/e.csv", "--target", "30"],
     "/nonexistent/e.csv"),
    (["boxes", "coefficient", "--effects", "{effects}", "--target", "30"], "effects.csv"),
    (["boxes", "coefficient", "--effects", "{empty}", "--target", "30"], "empty.mcap"),
    (["boxes", "coefficient", "--effects", "{effects}", "--target", "nan"], "--target"),
    (["demo", "--setup", "b0c0"], "b0c0"),
    (["demo", "--trial", "-3"], "--trial"),
]


@pytest.mark.parametrize(("args", "needle"), BAD_INPUT, ids=lambda v: " ".join(v)
                         if isinstance(v, list) else None)
def test_bad_input_is_one_line_naming_what_was_wrong(args, needle, bad_files):
    res = call_cli(*[a.format(**bad_files) for a in args])
    err = res.stderr
    assert res.returncode == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    errors = [line for line in lines if "error:" in line]
    assert errors == lines[-1:], err  # progress may come before it; the error is one line
    assert needle in lines[-1]


def test_bad_input_as_a_user_meets_it_is_one_line():
    res = run("train", "grasp", "--data", "/nonexistent/g", "--out", "/tmp/pbdlab-m",
              "--components", "5000", timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().count("\n") == 0 and "--components" in res.stderr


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


def test_demo_records_aligns_and_views_one_demonstration(tmp_path):
    # The demo's first part end to end; its skill steps run the same use cases as the
    # bottle, grasp and boxes workflow tests (the whole demo takes about 150 s, timed by hand
    # for the README).
    res = run("demo", "--out", str(tmp_path), "--no-robot", timeout=600)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "b3c2_t1.raw.mcap").exists()
    rrd = tmp_path / "b3c2_t1.rrd"
    assert rrd.stat().st_size > 10_000
    assert "nothing lost" in res.stdout and str(rrd) in res.stdout
    assert (tmp_path / "b3c2_t1.aligned.rrd").stat().st_size > 10_000
    assert "cycle b3c2_1 (phase I)" in res.stdout


@pytest.mark.skipif(not os.environ.get("PBDLAB_FULL_DEMO"),
                    reason="the whole demo (about 150 s); set PBDLAB_FULL_DEMO=1 to run it")
def test_demo_records_learns_and_opens_a_novel_bottle(tmp_path):
    res = run("demo", "--out", str(tmp_path), timeout=1800)
    assert res.returncode == 0, res.stderr
    # the second half: a reduced dataset learnt, and a bottle no demonstration used opened
    assert "REDUCED dataset" in res.stdout and "3 clusters" in res.stdout
    assert "b6: the cap came off" in res.stdout
    assert (tmp_path / "models" / "bottle" / "manifest.json").exists()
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
