"""The mimesis workflow through the CLI: box demonstrations recorded over zenoh, trained,
recognised, generated, corrected in words, and the effects regression (thesis ch. 5).

The commands run in this process (``call_cli``); the effects measured on the robot and the
``run boxes`` that uses them run as a user runs them, in their own processes."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from learning.arm_angles import ANGLE_NAMES
from tests.conftest import TrainedMimesis, call_cli, last_line, run_cli

PRIMITIVES = {"small", "big", "low", "high"}
# Thesis Table 5.1: coefficient of the small box, effect (box size lifted, cm).
TABLE_5_1 = ((1.0, 25.0), (0.8, 28.0), (0.5, 35.0), (0.2, 39.0), (0.0, 43.0))


def _fail_line(res: object) -> str:
    return last_line(getattr(res, "stderr", ""))


def test_training_reports_the_states_the_space_and_its_inputs(
        trained_mimesis: TrainedMimesis) -> None:
    out = trained_mimesis.train_stdout
    assert "4 primitives" in out and "10 states" in out and "5-fold CV prefers" in out
    report = json.loads((trained_mimesis.model / "report.json").read_text())
    assert set(report["primitives"]) == PRIMITIVES
    assert report["labels"]["small"] == "grasp small box"
    assert report["sequences_per_primitive"] == dict.fromkeys(PRIMITIVES, 9)  # 3 demos × 3
    sel = report["states_selection"]
    assert set(sel) == PRIMITIVES and all(s["folds"] == 3 for s in sel.values())
    d = np.asarray(report["distances"])
    assert d.shape == (4, 4) and np.allclose(d, d.T) and np.all(d[~np.eye(4, dtype=bool)] > 0)
    manifest = json.loads((trained_mimesis.model / "manifest.json").read_text())
    assert manifest["kind"] == "boxes" and len(manifest["trained_on"]) == 12
    assert all(len(f["sha256"]) == 64 for f in manifest["trained_on"])


@pytest.mark.parametrize("task", ["small", "big", "low", "high"])
def test_an_unseen_demonstration_is_named_by_its_nearest_proto_symbol(
        trained_mimesis: TrainedMimesis, task: str) -> None:
    rec = trained_mimesis.held_out / f"box_{task}_t1.raw.mcap"
    res = call_cli("boxes", "recognize", "--model", str(trained_mimesis.model), str(rec),
                  "--json")
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout)
    assert got["recognized"] == f"grasp {task} box"
    assert min(got["distances"], key=got["distances"].get) == got["recognized"]


def test_a_mixture_generates_a_motion_file_and_a_rerun_view(
        trained_mimesis: TrainedMimesis, tmp_path: Path) -> None:
    out, rrd = tmp_path / "motion.csv", tmp_path / "motion.rrd"
    res = call_cli("boxes", "generate", "--model", str(trained_mimesis.model),
                  "--mix", "small=0.3,big=0.7", "--out", str(out), "--rrd", str(rrd), "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["coefficients"] == {"big": 0.7, "high": 0.0, "low": 0.0, "small": 0.3}
    with out.open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t_s", *ANGLE_NAMES] and len(rows) - 1 == info["frames"] > 60
    q = np.array(rows[1:], dtype=float)
    assert np.allclose(np.diff(q[:, 0]), 1 / 30, atol=1e-5)
    assert rrd.stat().st_size > 1000
    verify = run_cli_rerun("rrd", "verify", str(rrd))
    assert verify.returncode == 0, verify.stderr


def run_cli_rerun(*args: str) -> object:
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "rerun", *args], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize(("mix", "message"), [
    ("small=0.3,big=0.6", "sum"),
    ("small=0.5,huge=0.5", "unknown primitive 'huge'"),
    ("small=1.2,big=-0.2", "extrapolate"),
    ("small", "not name=coefficient"),
])
def test_bad_mixtures_are_refused_saying_what_was_expected(
        trained_mimesis: TrainedMimesis, mix: str, message: str) -> None:
    res = call_cli("boxes", "generate", "--model", str(trained_mimesis.model), "--mix", mix)
    assert res.returncode == 2 and message in _fail_line(res), res.stderr


def test_extrapolation_only_when_asked_and_with_a_warning(
        trained_mimesis: TrainedMimesis) -> None:
    res = call_cli("boxes", "generate", "--model", str(trained_mimesis.model),
                  "--mix", "small=1.2,big=-0.2", "--extrapolate", "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["extrapolated"] is True
    assert "feasib" in res.stderr or "joint limits" in res.stderr


def test_a_spoken_correction_moves_the_mixture_towards_the_named_proto_symbol(
        trained_mimesis: TrainedMimesis) -> None:
    res = call_cli("boxes", "command", "--model", str(trained_mimesis.model), "--from",
                  "low=1", "not high enough, go higher to grasp", "--json")
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout)
    assert got["target"] == "high" and got["step"] == 0.25
    assert got["to"]["low"] == pytest.approx(0.75) and got["to"]["high"] == pytest.approx(0.25)
    assert got["frames"] > 60
    bad = call_cli("boxes", "command", "--model", str(trained_mimesis.model), "--from",
                  "low=1", "go sideways")
    assert bad.returncode == 2 and "unknown word" in bad.stderr and '"sideways"' in bad.stderr


def _table(tmp_path: Path, rows: tuple[tuple[float, float], ...]) -> Path:
    path = tmp_path / "effects.csv"
    path.write_text("small,big,effect\n" + "".join(f"{c},{1 - c},{e}\n" for c, e in rows))
    return path


def test_the_coefficient_for_a_wanted_size_comes_from_the_effects_regression(
        tmp_path: Path) -> None:
    table = _table(tmp_path, TABLE_5_1)
    c = np.array([r[0] for r in TABLE_5_1])
    slope, intercept = np.polyfit(c, [r[1] for r in TABLE_5_1], 1)
    # Table 5.2 from the same regression: 27 cm → 0.89 small, 30 cm → 0.72 small
    for target, thesis in ((27, 0.89), (30, 0.72)):
        res = call_cli("boxes", "coefficient", "--effects", str(table), "--target",
                      str(target), "--json")
        assert res.returncode == 0, res.stderr
        got = json.loads(res.stdout)
        assert got["small"] == pytest.approx((target - intercept) / slope)
        assert got["small"] + got["big"] == pytest.approx(1.0)
        assert got["small"] == pytest.approx(thesis, abs=0.01)


@pytest.mark.parametrize(("rows", "target", "message"), [
    ((), 36, "a regression needs at least 2"),
    (((0.5, 35.0),), 36, "a regression needs at least 2"),
    (TABLE_5_1, 60, "outside the measured range"),
])
def test_bad_effects_tables_and_targets_are_refused(tmp_path: Path, rows: tuple,
                                                    target: float, message: str) -> None:
    res = call_cli("boxes", "coefficient", "--effects", str(_table(tmp_path, rows)),
                  "--target", str(target))
    assert res.returncode == 2 and message in _fail_line(res), res.stderr


def test_an_effects_file_that_is_not_a_table_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "e.csv"
    path.write_text("")
    res = call_cli("boxes", "coefficient", "--effects", str(path), "--target", "30")
    assert res.returncode == 2 and "empty" in _fail_line(res)
    path.write_text("small,big,effect\n0.5,0.6,30\n")
    res = call_cli("boxes", "coefficient", "--effects", str(path), "--target", "30")
    assert res.returncode == 2 and "line 2" in _fail_line(res) and "sum to 1" in _fail_line(res)


def test_effects_are_measured_on_the_robot_and_an_unseen_size_is_lifted(
        trained_mimesis: TrainedMimesis, tmp_path: Path) -> None:
    eff = tmp_path / "effects.csv"
    res = run_cli("boxes", "effects", "--model", str(trained_mimesis.model), "--pair",
                  "small,big", "--out", str(eff))
    assert res.returncode == 0, res.stderr
    with eff.open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["small", "big", "effect"] and len(rows) == 6
    sizes = [(float(r[0]), float(r[2])) for r in rows[1:] if r[2]]
    assert len(sizes) >= 4
    # more of the big box's motion, a bigger box between the palms
    by_small = sorted(sizes)
    assert all(a[1] > b[1] for a, b in zip(by_small, by_small[1:], strict=False))
    cached = trained_mimesis.model / "effects" / "size.csv"
    assert cached.read_text() == eff.read_text()
    target_cm = round(0.5 * (by_small[0][1] + by_small[-1][1]), 1)
    run = run_cli("run", "boxes", "--model", str(trained_mimesis.model), "--size",
                  str(target_cm / 100), "--json")
    assert run.returncode == 0, run.stderr + run.stdout
    got = json.loads(run.stdout)
    assert got["success"] and got["lifted_m"] >= 0.05
    assert got["coefficients"]["small"] + got["coefficients"]["big"] == pytest.approx(1.0)
    assert 0.0 < got["coefficients"]["small"] < 1.0
    far = call_cli("run", "boxes", "--model", str(trained_mimesis.model), "--size", "0.9")
    assert far.returncode == 2 and "outside the measured range" in _fail_line(far)
