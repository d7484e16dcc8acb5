"""pbdlab sim grasps, train grasp and plan grasp as a user runs them."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from services.sim.grasp.catalogue import compound_path
from tests.conftest import SphereGrasps, call_cli, last_line, run_cli


@dataclass(frozen=True)
class Models:
    root: Path
    cylinder: Path  # model folder
    primitives: Path  # folder of primitive model folders (cylinder1, sphere)
    compound: Path  # a sphere on a cylinder, as the thesis' novel object but with a 5 cm ball


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory, sphere_grasps: SphereGrasps) -> Models:
    """``sim grasps`` and ``train grasp``: the cylinder's as a user runs them (their own
    processes), the sphere's the session's (in this process). The plans below check
    structure, not Table 3.1's rates, so the datasets are small (~180 and ~50 grasps for 4
    Gaussians)."""
    root = tmp_path_factory.mktemp("grasp")
    prims = root / "primitives"
    data = root / "cylinder1.data"
    res = run_cli("sim", "grasps", "--object", "cylinder1", "--out", str(data), "--n", "600",
                  "--seed", "3")
    assert res.returncode == 0, res.stderr
    assert "feasible grasps/s" in res.stdout
    # K and σ given: no planning scan (the sphere's model runs one)
    res = run_cli("train", "grasp", "--data", str(data), "--out", str(prims / "cylinder1"),
                  "--components", "4", "--sigma", "1")
    assert res.returncode == 0, res.stderr
    shutil.copytree(sphere_grasps.model, prims / "sphere")
    doc = json.loads(compound_path("novel_object").read_text())
    ball = next(p for p in doc["primitives"] if p["name"] == "sphere1")
    ball.update(name="sphere", a=[0.05, 0.05, 0.05], position=[0.0, 0.0, 0.075 + 0.04])
    compound = root / "ball_on_cylinder.json"
    compound.write_text(json.dumps(doc))
    return Models(root, prims / "cylinder1", prims, compound)


def _plan(*args: str) -> tuple[int, dict | str]:
    res = call_cli("plan", "grasp", *args)
    if res.returncode == 0:
        return 0, json.loads(res.stdout)
    return res.returncode, last_line(res.stderr)


def test_plan_prints_the_grasp_as_json(models: Models) -> None:
    code, out = _plan("--model", str(models.cylinder), "--pose", "0.25,0,0.02,1,0,0,0")
    assert code == 0 and isinstance(out, dict)
    assert len(out["position_m"]) == 3 and len(out["finger_joints_rad"]) == 4
    assert math.isclose(float(np.linalg.norm(out["quaternion_wxyz"])), 1.0, rel_tol=1e-9)
    assert out["projected"] is True  # 25 cm away: outside every Gaussian's 1 σ
    assert out["mahalanobis"] > 1.0 and out["plan_us"] > 0


def test_a_non_unit_quaternion_is_normalised(models: Models) -> None:
    _, unit = _plan("--model", str(models.cylinder), "--pose", "0.1,0.05,0,0.6,0,0.8,0")
    _, scaled = _plan("--model", str(models.cylinder), "--pose", "0.1,0.05,0,1.2,0,1.6,0")
    assert isinstance(unit, dict) and isinstance(scaled, dict)
    assert np.allclose(unit["position_m"], scaled["position_m"])
    assert np.allclose(unit["finger_joints_rad"], scaled["finger_joints_rad"])


@pytest.mark.parametrize(("pose", "needle"), [
    ("0.1,nan,0,1,0,0,0", "y not finite"),
    ("0.1,0,0,0,0,0,1e-9", "has no orientation"),
    ("0.1,0,0,1,0,0", "expected 7 numbers"),
])
def test_bad_poses_are_refused_naming_what_is_wrong(models: Models, pose: str,
                                                    needle: str) -> None:
    code, line = _plan("--model", str(models.cylinder), "--pose", pose)
    assert code == 2 and isinstance(line, str) and needle in line


def test_a_model_for_another_hand_is_refused(models: Models, tmp_path: Path) -> None:
    import shutil

    other = tmp_path / "other"
    shutil.copytree(models.cylinder, other)
    manifest = json.loads((other / "manifest.json").read_text())
    manifest["hand_urdf_sha256"] = "0" * 64
    (other / "manifest.json").write_text(json.dumps(manifest))
    code, line = _plan("--model", str(other), "--pose", "0.2,0,0,1,0,0,0")
    assert code == 2 and isinstance(line, str) and "trained for another hand" in line


def test_a_novel_object_is_planned_from_its_primitives(models: Models) -> None:
    code, out = _plan("--object", str(models.compound), "--primitives",
                      str(models.primitives), "--pose", "0.3,0.1,0.1,1,0,0,0")
    assert code == 0 and isinstance(out, dict)
    assert out["primitives"] == 2 and out["feasible"] is True
    assert out["primitive"] in (0, 1)


def test_an_object_file_with_a_negative_size_is_refused(models: Models, tmp_path: Path) -> None:
    doc = json.loads(models.compound.read_text())
    doc["primitives"][1]["a"][0] = -0.05
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    code, line = _plan("--object", str(bad), "--primitives", str(models.primitives),
                       "--pose", "0.3,0,0,1,0,0,0")
    assert code == 2 and isinstance(line, str)
    assert "bad.json" in line and "primitives[1].a[0]" in line


def test_training_on_a_folder_that_is_not_a_dataset_is_refused(tmp_path: Path) -> None:
    res = call_cli("train", "grasp", "--data", str(tmp_path), "--out", str(tmp_path / "m"))
    assert res.returncode == 2 and "not a grasp dataset" in last_line(res.stderr)


def test_more_gaussians_than_grasps_is_one_line_naming_the_parameter(models: Models,
                                                                      tmp_path: Path) -> None:
    res = call_cli("train", "grasp", "--data", str(models.root / "cylinder1.data"), "--out",
                   str(tmp_path / "m"), "--components", "900")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "n_components" in last_line(res.stderr) and "900" in last_line(res.stderr)


def test_bench_plans_and_executes_and_prints_the_table_3_1_row(models: Models,
                                                               tmp_path: Path) -> None:
    rrd = tmp_path / "bench.rrd"  # --save: the live view's file of the bench, as it ends
    res = run_cli("bench", "grasp", "--model", str(models.cylinder), "--queries", "20",
                  "--json", "--save", str(rrd), timeout=300)
    assert res.returncode == 0, res.stderr
    from tests.test_live import rows, verified

    assert verified(rrd, tmp_path) and sum(rows(rrd).values()) > 0
    row = json.loads(res.stdout)
    manifest = json.loads((models.cylinder / "manifest.json").read_text())
    # 4 Gaussians fitted at 1 σ (both given: no planning scan, nothing dropped)
    assert row["queries"] == 20 and row["components"] == manifest["metrics"]["components"] <= 4
    assert row["training_size"] == manifest["metrics"]["training_size"]
    for key in ("force_closure_rate", "lift_rate", "collision_rate", "projected_rate"):
        assert 0.0 <= row[key] <= 1.0
    assert row["lift_rate"] <= 1.0 - row["collision_rate"] + 1e-12  # no lift from a collision
    assert row["plan_us_median"] > 0 and row["plan_us_p99"] >= row["plan_us_median"]
    assert row["sigma"] == manifest["metrics"]["sigma"] and row["approach_m"] == 0.0
    assert row["force_closure_rate_as_planned"] == row["force_closure_rate"]
    assert row["backed_off_rate"] == 0.0
    text = call_cli("bench", "grasp", "--model", str(models.cylinder), "--queries", "10",
                    "--no-lift", "--sigma", "0.25", "--approach-cm", "3")
    assert text.returncode == 0 and "Force-closure grasp found" in text.stdout
    assert "cut-off 0.25 σ" in text.stdout and "guarded approach of 3 cm" in text.stdout
    bad = call_cli("bench", "grasp", "--model", str(models.cylinder), "--sigma", "0")
    assert bad.returncode == 2 and "--sigma: 0 is outside (0, 10]" in bad.stderr


def test_bench_of_a_compound_object_gives_the_table_3_2_row_in_the_same_fields(
        models: Models) -> None:
    res = call_cli("bench", "grasp", "--object", str(models.compound), "--primitives",
                   str(models.primitives), "--queries", "12", "--no-lift", "--json")
    assert res.returncode == 0, res.stderr
    row = json.loads(res.stdout)
    single = call_cli("bench", "grasp", "--model", str(models.cylinder), "--queries", "3",
                      "--no-lift", "--json")
    assert set(json.loads(single.stdout)) <= set(row)  # every field of a Table 3.1 row
    assert row["queries"] == 12 and row["object"] == str(models.compound)
    assert 0 < row["components_kept"] <= row["components"]
    assert 0.0 <= row["force_closure_rate"] <= 1.0 and row["feasible_rate"] is not None
    text = call_cli("bench", "grasp", "--object", str(models.compound), "--primitives",
                    str(models.primitives), "--queries", "4", "--no-lift")
    assert text.returncode == 0 and "Number of training data          —" in text.stdout
    alone = call_cli("bench", "grasp", "--object", str(models.compound))
    assert alone.returncode == 2 and "--primitives" in last_line(alone.stderr)
    missing = call_cli("bench", "grasp", "--object", str(models.compound), "--primitives",
                       str(models.root / "nowhere"), "--queries", "2")
    assert missing.returncode == 2 and "no model for primitive" in last_line(missing.stderr)
