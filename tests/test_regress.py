"""``pbdlab regress``: golden runs of the committed recordings and models in tests/data/regress
(tests/data/regenerate.sh makes them), through the real replay, zenoh on loopback, the
recorder, the aligner and the three models; and the comparison on its own."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from recorder.alignment import AlignParams
from services.app.golden import Metric, Tolerance, compare, read_tolerances
from services.app.regress import CheckRequest, RecordRequest, check_golden, record_golden
from tests.conftest import REPO, call_cli, last_line

pytest_plugins = ["pytester"]

DATA = REPO / "tests" / "data" / "regress"
COMMITTED = DATA / "golden"
RAW = ("b3c2_t2.raw.mcap", "box_small_t1.raw.mcap", "run_b1.mcap")
MODELS = ("bottle", "grasp", "boxes")


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of tests/data/regress with a golden recorded afresh by ``pbdlab regress
    record`` in ``golden/`` (the committed one is ``committed/``)."""
    root = tmp_path_factory.mktemp("regress") / "regress"
    shutil.copytree(DATA, root)
    (root / "golden").rename(root / "committed")
    res = call_cli("regress", "record", str(root / "golden"),
                   "--raw", *[str(root / "raw" / f) for f in RAW],
                   *[a for m in MODELS for a in ("--model", str(root / "models" / m))])
    assert res.returncode == 0, res.stderr
    assert last_line(res.stdout).startswith(f"golden: {root / 'golden' / 'golden.json'}")
    return root


def copy_of(tree: Path, tmp_path: Path) -> Path:
    """A private copy of the tree (a test may tamper with it); its golden folder."""
    shutil.copytree(tree, tmp_path / "regress")
    return tmp_path / "regress" / "golden"


def metric_ids(golden: Path) -> list[str]:
    return [m["id"] for m in json.loads((golden / "golden.json").read_text())["metrics"]]


def test_recording_the_golden_again_gives_the_committed_values(tree: Path) -> None:
    fresh = json.loads((tree / "golden" / "golden.json").read_text())
    committed = json.loads((tree / "committed" / "golden.json").read_text())
    assert fresh["raw"] == committed["raw"] and fresh["models"] == committed["models"]
    assert fresh["inputs"] == committed["inputs"]
    tol = read_tolerances(tree / "committed")
    assert [m["id"] for m in fresh["metrics"]] == [m["id"] for m in committed["metrics"]]
    for f, c in zip(fresh["metrics"], committed["metrics"], strict=True):
        gold = Metric.from_json(c, "committed")
        result = compare(gold, Metric.from_json(f, "fresh"), tol.of(gold.id, gold.kind))
        assert result.passed, result.line()
    kinds = {m["kind"] for m in fresh["metrics"]}
    assert {"align.offset_s", "align.drift_ppm", "align.segments", "align.cycles",
            "bottle.clusters", "run.commands", "run.responsibilities", "grasp.plans",
            "boxes.motions", "boxes.recognized", "recording.messages"} <= kinds


def test_check_of_the_committed_golden_passes_with_one_line_per_metric(
        tree: Path, tmp_path: Path) -> None:
    report, junit = tmp_path / "report.json", tmp_path / "report.xml"
    res = call_cli("regress", "check", str(tree / "committed"), "--report", str(report),
                   "--junit", str(junit))
    assert res.returncode == 0, res.stdout + res.stderr
    lines = res.stdout.splitlines()
    ids = ([f"{r}/raw/sha256" for r in ("b3c2_t2", "box_small_t1", "run_b1")]
           + [f"{k}/model/sha256" for k in MODELS] + metric_ids(tree / "committed"))
    for metric_id in ids:
        assert sum(line.startswith(f"PASS {metric_id}: ") for line in lines) == 1, metric_id
    assert lines[-1].startswith(f"pass: {len(ids)} passed, 0 failed")
    cases = ET.parse(junit).getroot().findall("./testsuite/testcase")
    assert [c.get("name") for c in cases] == ids
    assert not any(c.find("failure") is not None for c in cases)
    data = json.loads(report.read_text())
    assert data["passed"] and len(data["metrics"]) == len(ids)


def test_a_lower_low_pass_cut_off_fails_at_the_first_cycle_that_moves(tree: Path) -> None:
    res = check_golden(CheckRequest(tree / "golden", params=AlignParams(cutoff_hz=8.0)))
    assert not res.passed
    by_id = {r.id: r for r in res.results}
    assert by_id["align/params"].line() == ("FAIL align/params: first divergence at "
                                            "cutoff_hz: 8.0 vs golden 10.0 (1 of 12 values "
                                            "differ)")
    for moved in ("b3c2_t2/align/segments", "b3c2_t2/align/cycles", "b3c2_t2/bottle/loglik"):
        assert by_id[moved].status == "fail", moved
    # the clocks come from the unfiltered taps; the robot run and the other models do not
    # read the alignment
    for same in ("b3c2_t2/align/offset_s", "run_b1/bottle/commands", "grasp/plans",
                 "box_small_t1/boxes/distances"):
        assert by_id[same].status == "pass", same
    first = res.first_divergence()
    assert first is not None
    assert first.startswith("b3c2_t2.raw.mcap, b3c2_t2/align/segments: b3c2_"), first
    assert "start_s" in first or "end_s" in first
    assert f"first divergence: {first}" in res.lines()


def test_a_changed_raw_file_fails_on_its_hash_and_its_metrics_are_skipped(
        tree: Path, tmp_path: Path) -> None:
    golden = copy_of(tree, tmp_path)
    raw = golden.parent / "raw" / "b3c2_t2.raw.mcap"
    data = bytearray(raw.read_bytes())
    data[len(data) // 2] ^= 0xFF
    raw.write_bytes(bytes(data))
    res = call_cli("regress", "check", str(golden))
    assert res.returncode == 1, res.stderr
    lines = res.stdout.splitlines()
    assert any(line.startswith("FAIL b3c2_t2/raw/sha256: first divergence at") for line in lines)
    assert "SKIP b3c2_t2/align/segments: not run: the raw file changed" in lines
    assert any(line.startswith("PASS run_b1/bottle/commands") for line in lines)
    assert any(line.startswith("first divergence: b3c2_t2.raw.mcap, b3c2_t2/raw/sha256")
               for line in lines)
    assert lines[-1].startswith("REGRESSION: ")


def test_an_edited_golden_value_and_a_tightened_tolerance_fail_where_they_were_edited(
        tree: Path, tmp_path: Path) -> None:
    golden = copy_of(tree, tmp_path)
    doc = json.loads((golden / "golden.json").read_text())
    metrics = {m["id"]: m for m in doc["metrics"]}
    offsets = metrics["b3c2_t2/align/offset_s"]
    i = offsets["rows"].index("mocap")
    offsets["values"][i][0] += 5e-7  # inside the default 1 µs
    cmds = metrics["run_b1/bottle/commands"]
    cmds["values"][100][1] += 1e-6  # grip at tick 100, far outside 1e-9
    (golden / "golden.json").write_text(json.dumps(doc))
    tol = json.loads((golden / "tolerances.json").read_text())
    tol["metrics"]["b3c2_t2/align/offset_s"] = {"atol": 1e-7, "rtol": 0.0, "why": "test"}
    (golden / "tolerances.json").write_text(json.dumps(tol))

    res = check_golden(CheckRequest(golden))
    by_id = {r.id: r for r in res.results}
    off = by_id["b3c2_t2/align/offset_s"]
    assert off.status == "fail" and off.first_where == "mocap" and off.n_over == 1
    assert "tol 1e-07 s" in off.line()
    run = by_id["run_b1/bottle/commands"]
    t = cmds["t_s"][100]
    assert run.first_where == f"{cmds['rows'][100]} t = {t:.3f} s, grip_n"
    assert run.max_abs == pytest.approx(1e-6, rel=1e-6)
    assert [r.id for r in res.results if r.status == "fail"] == [off.id, run.id]
    assert res.first_divergence() == f"b3c2_t2.raw.mcap, {off.id}: {off.divergence()}"


@pytest.mark.parametrize("edit, message", [
    (None, "no such golden folder"),
    ("not json", "golden.json: not valid JSON (line 1"),
    ('{"format": "pbdlab-golden", "version": 1, "raw": {}}', "'raw' missing or not a list"),
])
def test_a_missing_or_malformed_golden_is_one_line_and_exit_2(
        tmp_path: Path, edit: str | None, message: str) -> None:
    golden = tmp_path / "golden"
    if edit is not None:
        golden.mkdir()
        (golden / "golden.json").write_text(edit)
    res = call_cli("regress", "check", str(golden))
    assert res.returncode == 2
    assert res.stdout == ""
    assert len(res.stderr.strip().splitlines()) == 1 and message in res.stderr, res.stderr


def test_bad_tolerances_or_a_model_of_another_kind_are_exit_2(
        tree: Path, tmp_path: Path) -> None:
    golden = tmp_path / "small"
    res = call_cli("regress", "record", str(golden), "--raw",
                   str(tree / "raw" / "box_small_t1.raw.mcap"),
                   "--model", str(tree / "models" / "grasp"))
    assert res.returncode == 0, res.stderr
    res = call_cli("regress", "check", str(golden), "--model", str(tree / "models" / "boxes"))
    assert res.returncode == 2
    assert res.stderr.strip() == (f"pbdlab regress: error: {tree / 'models' / 'boxes'}: a "
                                  f"boxes model, but the golden holds grasp models (record "
                                  f"one with a boxes model to check it)")
    tol = json.loads((golden / "tolerances.json").read_text())
    tol["kinds"]["grasp.plans"]["atol"] = -1
    (golden / "tolerances.json").write_text(json.dumps(tol))
    res = call_cli("regress", "check", str(golden))
    assert res.returncode == 2
    assert "kinds.grasp.plans: atol must be a finite number ≥ 0, got -1" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_the_pytest_fixture_passes_a_golden_and_fails_an_edited_one(
        tree: Path, pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> None:
    golden = pytester.path / "golden"
    record_golden(RecordRequest(golden, (tree / "raw" / "box_small_t1.raw.mcap",),
                                (tree / "models" / "grasp",)))
    edited = pytester.path / "edited"
    shutil.copytree(golden, edited)
    doc = json.loads((edited / "golden.json").read_text())
    plans = next(m for m in doc["metrics"] if m["id"] == "grasp/plans")
    plans["values"][3][0] += 1e-3
    (edited / "golden.json").write_text(json.dumps(doc))
    pytester.makepyfile(test_mine="""
        def test_golden(pbdlab_regress):
            result = pbdlab_regress("golden", junit="golden.xml")
            assert result.passed

        def test_edited(pbdlab_regress):
            pbdlab_regress("edited")
    """)
    # the installed entry point is not what is under test: load the module by name
    monkeypatch.setenv("PYTEST_DISABLE_PLUGIN_AUTOLOAD", "1")
    run = pytester.runpytest("-p", "services.testing")
    run.assert_outcomes(passed=1, failed=1)
    run.stdout.fnmatch_lines(["*FAIL grasp/plans: max |Δ| 0.001 at pose 3, x_m; first "
                              "divergence at pose 3, x_m:*",
                              "*first divergence: grasp/plans: pose 3, x_m:*"])
    assert (pytester.path / "golden.xml").exists()


def test_the_plugin_is_an_entry_point_and_imports_nothing_of_pbdlab() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert project["entry-points"]["pytest11"] == {"pbdlab": "services.testing"}
    code = ("import sys, services.testing; print(sorted(m for m in sys.modules if "
            "m.split('.')[0] in ('services', 'learning', 'recorder', 'numpy', 'zenoh')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=REPO, check=True).stdout
    assert out.strip() == "['services', 'services.testing']"


def test_each_cycle_goes_to_the_module_the_trainer_clustered_it_in(tree: Path) -> None:
    """The golden's cycle → module (the largest summed forward log-likelihood) matches
    Algorithm 1's clusters of the same trial in the model's report."""
    doc = json.loads((tree / "committed" / "golden.json").read_text())
    got = next(m for m in doc["metrics"] if m["id"] == "b3c2_t2/bottle/clusters")
    report = json.loads((tree / "models" / "bottle" / "report" / "report.json").read_text())
    trained = {label: f"cluster{k + 1}" for k, members in enumerate(report["members"])
               for label in members}
    assert got["values"] == [[trained[f"{label}/t2"]] for label in got["rows"]]
    assert {v[0] for v in got["values"]} == {"cluster1", "cluster2"}


# ------------------------------------------------------------------ the comparison alone


def table(values: list[list[object]], **kw: object) -> Metric:
    return Metric.table("f/m", "k", ["a", "b"], values, **kw)  # type: ignore[arg-type]


def test_numbers_pass_within_atol_plus_rtol_and_null_matches_only_null() -> None:
    tol = Tolerance(1e-6, 1e-3)
    gold = table([[1.0, None], [100.0, 2.0]], rows=["x", "y"])
    assert compare(gold, table([[1.0 + 9e-7, None], [100.1, 2.0]], rows=["x", "y"]),
                   tol).passed
    r = compare(gold, table([[1.0, 0.0], [100.2, 2.0]], rows=["x", "y"]), tol)
    assert (r.status, r.n_over, r.first_where, r.max_where) == ("fail", 2, "x, b", "x, b")
    assert r.max_abs == float("inf") and r.first_golden is None and r.first_got == 0.0


def test_labels_are_exact_and_a_moved_row_is_the_divergence() -> None:
    tol = Tolerance(1.0, 1.0)
    gold = table([["I", 1.0], ["II", 2.0]], rows=["c_1", "c_2"], t_s=[0.5, 0.6])
    assert compare(gold, table([["II", 1.0], ["II", 2.0]], rows=["c_1", "c_2"],
                               t_s=[0.5, 0.6]), tol).first_where == "c_1 t = 0.500 s, a"
    moved = compare(gold, table([["I", 1.0], ["II", 2.0]], rows=["c_1", "c_2"],
                                t_s=[0.5, 0.61]), tol)
    assert moved.divergence() == "c_2, row 1: t = 0.610 s vs golden t = 0.600 s"
    short = compare(gold, table([["I", 1.0]], rows=["c_1"], t_s=[0.5]), tol)
    assert short.divergence() == "c_2 t = 0.600 s: 1 rows (this row missing) vs golden 2 rows"
