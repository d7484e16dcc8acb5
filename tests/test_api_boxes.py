"""The motion-primitive routes of ``pbdlab serve`` (thesis ch. 5) through the real app, and
``pbdlab run boxes --api`` against a real service: what the routes answer is what the
application layer gives in process, and no bad input gives a 5xx.

The model is the session's trained mimesis model, copied (without any kept effects table)
into this module's models folder as ``boxes``, beside a grasp model, ``wrong``."""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from learning.arm_angles import ANGLE_NAMES
from learning.motion_words import GRAMMAR
from services.api.app import ServiceConfig, create_app
from services.api.client import ApiError, Client
from tests.conftest import (
    Procs,
    TrainedMimesis,
    call_cli,
    fuzz,
    last_line,
    rewrite_mcap,
    start_service,
)

MIX = {"small": 0.3, "big": 0.7}
# Thesis Table 5.1: coefficient of the small box, effect (box size lifted, cm).
TABLE_5_1 = "small,big,effect\n1,0,25\n0.8,0.2,28\n0.5,0.5,35\n0.2,0.8,39\n0,1,43\n"
SENTENCE = "not high enough, go higher to grasp"


def _copy_model(src: Path, dst: Path) -> Path:
    """The model folder without what earlier runs kept in it (effects tables)."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("effects"))
    return dst


def _grasp_model(out: Path) -> Path:
    """A grasp model (another kind) fitted to 80 random grasps and written as the trainer
    writes one: enough for the registry to load it and the boxes routes to refuse it."""
    from learning.grasp import GraspModel
    from learning.rotations import quat_to_o6
    from services.sim.grasp.catalogue import object_spec
    from services.sim.hand import hand_sha256
    from services.trainer.artifact import FittedModel
    from services.trainer.grasp import GRASP_KIND, GRASP_VERSION

    rng = np.random.default_rng(0)
    q = rng.normal(size=(80, 4))
    X = np.column_stack([0.05 * rng.normal(size=(80, 3)),
                         quat_to_o6(q / np.linalg.norm(q, axis=1, keepdims=True)),
                         rng.uniform(0.0, 1.0, size=(80, 4))])
    info = {"trained_on": [], "object": object_spec("sphere").to_dict(),
            "hand_urdf_sha256": hand_sha256(), "parameters": {"seed": 0}, "metrics": {}}
    FittedModel(GRASP_KIND, GRASP_VERSION, GraspModel(2, random_state=0).fit(X).to_arrays(),
                info, {}).write(out)
    return out


@pytest.fixture(scope="module")
def models(trained_mimesis: TrainedMimesis, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("models")
    _copy_model(trained_mimesis.model, root / "boxes")
    _grasp_model(root / "wrong")
    return root


@pytest.fixture(scope="module")
def http(models: Path) -> Iterator[TestClient]:
    with TestClient(create_app(ServiceConfig(models=models))) as client:
        yield client


@pytest.fixture(scope="module")
def api(http: TestClient) -> Client:
    return Client(http=http)


def _raw_angles(recording: Path) -> np.ndarray:
    """A recording's arm angles on the 30 Hz grid, unfiltered, as the trainer reads them."""
    from learning.kinect_motion import skeleton_to_angles
    from recorder.reading import read_recording

    sk = read_recording(recording).skeleton
    assert sk is not None
    order = np.argsort(sk.stamp_ns, kind="stable")
    _, q = skeleton_to_angles(sk.stamp_ns[order], sk.position_m[order], sk.state[order],
                              sk.joint_names, rate_hz=30.0)
    return q


def test_a_generated_motion_is_the_in_process_one_as_json_and_as_csv(
        api: Client, models: Path) -> None:
    from services.app.boxes import GenerateRequest, generate, motion_csv

    here = generate(GenerateRequest(models / "boxes", "small=0.3,big=0.7", seed=3))
    got = api.generate("boxes", MIX, seed=3)
    assert got["coefficients"] == here.coefficients == {"big": 0.7, "high": 0.0, "low": 0.0,
                                                        "small": 0.3}
    assert got["angles"] == list(ANGLE_NAMES) and got["rate_hz"] == 30.0
    assert got["frames"] == here.frames == len(got["motion"]) > 60
    assert np.array_equal(np.array(got["motion"]), here.motion.angles)  # every bit
    assert np.array_equal(np.array(got["t_s"]), here.motion.t_s)
    assert api.generate_csv("boxes", MIX, seed=3) == motion_csv(here.motion)
    other = api.generate("boxes", MIX, seed=4)
    assert not np.array_equal(np.array(other["motion"][:60]), here.motion.angles[:60])


def test_extrapolation_only_when_asked(api: Client) -> None:
    beyond = {"small": 1.2, "big": -0.2}
    with pytest.raises(ApiError, match="extrapolat") as refused:
        api.generate("boxes", beyond)
    assert refused.value.status == 422
    assert api.generate("boxes", beyond, extrapolate=True)["extrapolated"] is True


def test_an_uploaded_recording_is_named_as_in_process(
        api: Client, models: Path, trained_mimesis: TrainedMimesis) -> None:
    from services.app.boxes import recognize

    for task in ("small", "big", "low", "high"):
        rec = trained_mimesis.held_out / f"box_{task}_t1.raw.mcap"
        here = recognize(models / "boxes", rec)
        got = api.recognize_recording("boxes", rec)
        assert got["recognized"] == here["recognized"] == f"grasp {task} box"
        assert got["distances"] == pytest.approx(here["distances"])
        assert got["setup"] == f"box_{task}" and got["source"] == "recording"


def test_a_motion_sent_as_angles_is_named_as_its_recording(
        api: Client, models: Path, trained_mimesis: TrainedMimesis) -> None:
    from services.app.boxes import recognize

    rec = trained_mimesis.held_out / "box_low_t1.raw.mcap"
    here = recognize(models / "boxes", rec)
    q = _raw_angles(rec)
    got = api.recognize("boxes", q, 30.0)
    assert got["recognized"] == here["recognized"] == "grasp low box"
    assert got["distances"] == pytest.approx(here["distances"])
    assert got["source"] == "angles" and got["setup"] is None
    # the same motion at 60 Hz (every frame and a midpoint between) is resampled to 30 Hz
    doubled = np.empty((2 * len(q) - 1, 8))
    doubled[0::2], doubled[1::2] = q, 0.5 * (q[:-1] + q[1:])
    at_60 = api.recognize("boxes", doubled, 60.0)
    assert at_60["recognized"] == "grasp low box"
    assert at_60["distances"] == pytest.approx(here["distances"], rel=1e-6)


def test_a_spoken_correction_is_the_in_process_one(api: Client, models: Path) -> None:
    from services.app.boxes import CorrectRequest, correct

    here = correct(CorrectRequest(models / "boxes", "low=1", SENTENCE, seed=2))
    got = api.command("boxes", {"low": 1.0}, SENTENCE, seed=2)
    assert got["target"] == "high" and got["step"] == 0.25
    assert got["from"] == here.start and got["to"] == got["coefficients"] == here.to
    assert got["to"]["low"] == pytest.approx(0.75) and got["to"]["high"] == pytest.approx(0.25)
    assert np.array_equal(np.array(got["motion"]), here.motion.motion.angles)
    with pytest.raises(ApiError, match='unknown word.*"sideways"') as bad:
        api.command("boxes", {"low": 1.0}, "go sideways")
    assert bad.value.status == 422


def test_the_coefficient_comes_from_an_inline_or_a_kept_effects_table(
        api: Client, models: Path, tmp_path: Path) -> None:
    from services.app.boxes import coefficient

    table = tmp_path / "size.csv"
    table.write_text(TABLE_5_1)
    here = coefficient(table, 27.0)
    got = api.coefficient("boxes", 27.0, effects_csv=TABLE_5_1)
    assert got["coefficients"] == here.coefficients
    assert got["coefficients"]["small"] == pytest.approx(0.89, abs=0.01)  # Table 5.2
    assert got["regression"]["slope"] == here.regression.slope and got["regression"]["n"] == 5
    assert got["table"] == "inline" and got["extrapolated"] is False
    with pytest.raises(ApiError, match="no size effects table kept") as missing:
        api.coefficient("boxes", 27.0, kind="size")
    assert missing.value.status == 404
    kept = models / "boxes" / "effects" / "size.csv"
    kept.parent.mkdir(exist_ok=True)
    kept.write_text(TABLE_5_1)
    try:
        got_kept = api.coefficient("boxes", 27.0, kind="size")
    finally:
        kept.unlink()
    assert got_kept["coefficients"] == here.coefficients
    assert got_kept["table"] == "effects/size.csv"
    with pytest.raises(ApiError, match="outside the measured range") as far:
        api.coefficient("boxes", 60.0, effects_csv=TABLE_5_1)
    assert far.value.status == 422
    beyond = api.coefficient("boxes", 60.0, effects_csv=TABLE_5_1, extrapolate=True)
    assert beyond["extrapolated"] is True and beyond["coefficients"]["small"] < 0
    assert any("feasibility" in w for w in beyond["warnings"])
    with pytest.raises(ApiError, match="names 'tiny'") as foreign:
        api.coefficient("boxes", 30.0, effects_csv=TABLE_5_1.replace("small", "tiny"))
    assert foreign.value.status == 422


def _with_a_late_stamp(src: Path, dst: Path, late_s: float) -> Path:
    """``src`` rewritten message by message with its last skeleton frame's device stamp
    moved ``late_s`` later (a garbled stamp)."""
    from mcap.reader import make_reader

    from schemas.skeleton_pb2 import SkeletonFrame

    with src.open("rb") as f:
        topics = [c.topic for _, c, _ in make_reader(f).iter_messages(log_time_order=False)]
    last = max(i for i, t in enumerate(topics) if t.endswith("/skeleton"))

    def garble(i: int, _channel: object, data: bytes) -> bytes:
        if i != last:
            return data
        frame = SkeletonFrame.FromString(data)
        frame.stamp_ns += int(late_s * 1e9)
        return frame.SerializeToString()

    return rewrite_mcap(src, dst, edit=garble)


def test_a_recording_with_a_garbled_stamp_is_refused_before_it_is_put_on_a_grid(
        api: Client, trained_mimesis: TrainedMimesis, tmp_path: Path) -> None:
    # Without the check, the 30 Hz grid would run to the garbled stamp (here 60k frames; a
    # stamp days off asks for gigabytes).
    late = _with_a_late_stamp(trained_mimesis.held_out / "box_small_t1.raw.mcap",
                              tmp_path / "late.raw.mcap", 2000.0)
    with pytest.raises(ApiError, match="spans 20.. s from its first stamp to its last; at "
                                       "most 1200 s") as refused:
        api.recognize_recording("boxes", late)
    assert refused.value.status == 422


def _body(n_rows: int, rate_hz: float = 30.0, value: float = 0.1) -> dict[str, Any]:
    return {"angles": [[value] * 8] * n_rows, "rate_hz": rate_hz}


GEN, REC, CMD, COEF = (f"/v1/models/boxes/{r}" for r in
                       ("generate", "recognize", "command", "coefficient"))
# (path, request keywords, status, a fragment of the answer)
BAD_INPUTS: list[tuple[str, dict[str, Any], int, str]] = [
    ("/v1/models/nope/generate", {"json": {"mix": MIX}}, 404, "not in the registry"),
    ("/v1/models/wrong/generate", {"json": {"mix": MIX}}, 409, "is a grasp model"),
    ("/v1/models/wrong/recognize", {"json": _body(20)}, 409, "is a grasp model"),
    ("/v1/models/.hidden/command", {"json": {"mix": MIX, "sentence": "go higher"}}, 422,
     "should match pattern"),
    (GEN, {"json": {"mix": {"small": 0.3, "big": 0.6}}}, 422, "expected a sum of 1"),
    (GEN, {"json": {"mix": {"small": 0.5, "huge": 0.5}}}, 422, "unknown primitive 'huge'"),
    (GEN, {"json": {"mix": {}}}, 422, "at least 1 item"),
    (GEN, {"json": {"mix": {"small": 6.0, "big": -5.0}, "extrapolate": True}}, 422,
     "less than or equal to 5"),
    (GEN, {"json": {"mix": {"small": -4.0, "big": 5.0}, "extrapolate": True}}, 422,
     "no feasible duration"),
    (GEN, {"json": {"mix": MIX, "colour": "red"}}, 422, "Extra inputs"),
    (GEN, {"json": {"mix": MIX, "seed": -1}}, 422, "greater than or equal to 0"),
    (GEN, {"json": {"mix": MIX, "seed": "1"}}, 422, "valid integer"),
    (GEN, {"json": {"mix": {"small": "0.3", "big": 0.7}}}, 422, "valid number"),
    (GEN, {"content": b'{"mix": {"small": NaN, "big": 1}}',
           "headers": {"Content-Type": "application/json"}}, 422, "JSON decode error"),
    (GEN, {"json": [MIX]}, 422, "valid dictionary"),
    (REC, {"json": {"angles": [[0.1] * 8, [0.1] * 7] * 6, "rate_hz": 30.0}}, 422,
     '"angles",1],"msg":"List should have at least 8 items'),
    (REC, {"json": {"angles": [], "rate_hz": 30.0}}, 422, "at least 10 items"),
    (REC, {"json": _body(20_001)}, 422, "at most 20000 items"),
    (REC, {"json": _body(20_000)}, 422, "at most 120 s"),
    (REC, {"json": _body(20, rate_hz=0.0)}, 422, "rate_hz"),
    (REC, {"json": _body(20, value=100.0)}, 422, "less than or equal to 12.56"),
    (REC, {"json": _body(300)}, 422, "expected a movement faster than"),
    (REC, {"json": {"angles": [[0.1] * 8] * 20}}, 422, "rate_hz"),
    (REC, {"content": b"{", "headers": {"Content-Type": "application/json"}}, 422,
     "json_invalid"),
    (REC, {"content": b"garbage" * 100, "headers": {"Content-Type": "application/octet-stream"}},
     422, "recording: not an MCAP file"),
    (REC, {"content": b"", "headers": {"Content-Type": "application/octet-stream"}}, 422,
     "not an MCAP file"),
    (REC, {"content": b"\x89MCAP0\r\n" + bytes(range(256)) * 8,
           "headers": {"Content-Type": "application/octet-stream"}}, 422, "recording"),
    (REC, {"content": b"0.1,0.2", "headers": {"Content-Type": "text/csv"}}, 415,
     "expected application/json"),
    (REC, {"content": b"x"}, 415, "Content-Type"),
    (CMD, {"json": {"mix": {"low": 1.0}}}, 422, "sentence"),
    (CMD, {"json": {"mix": {"low": 1.0}, "sentence": "go higher " * 60}}, 422,
     "at most 500"),
    (CMD, {"json": {"mix": {"low": 1.0}, "sentence": "higher and lower"}}, 422,
     "unknown word"),
    (CMD, {"json": {"mix": {"low": 1.0}, "sentence": "go higher, go lower"}}, 422,
     "contradictory directions"),
    (CMD, {"json": {"mix": {"low": 0.5}, "sentence": "go higher"}}, 422, "sum of 1"),
    (COEF, {"json": {"target": 30.0}}, 422, "give either effects_csv"),
    (COEF, {"json": {"target": 30.0, "kind": "size", "effects_csv": TABLE_5_1}}, 422,
     "not both"),
    (COEF, {"json": {"target": 30.0, "kind": "size", "effects_csv": None}}, 422,
     "give either"),
    (COEF, {"json": {"target": 30.0, "kind": "width"}}, 422, "'size' or 'height'"),
    (COEF, {"json": {"target": 30.0, "effects_csv": "a,b\n"}}, 422, "header"),
    (COEF, {"json": {"target": 0.0, "effects_csv": "\r0"}}, 422, "effects_csv: not CSV"),
    (COEF, {"json": {"target": 30.0, "effects_csv": "small,big,effect\n0.5,0.5,30\n"}}, 422,
     "at least 2"),
    (COEF, {"json": {"target": 30.0, "effects_csv": "small,big,effect\n0.5,0.6,30\n"}},
     422, "sum to 1"),
    (COEF, {"json": {"target": 1e9, "effects_csv": TABLE_5_1}}, 422,
     "less than or equal to 10000"),
]


@pytest.mark.parametrize(("path", "kw", "status", "fragment"), BAD_INPUTS,
                         ids=[f"{i}-{b[0].rsplit('/', 1)[-1]}-{b[2]}"
                              for i, b in enumerate(BAD_INPUTS)])
def test_bad_inputs_are_refused_with_a_4xx_that_says_why(
        http: TestClient, path: str, kw: dict[str, Any], status: int, fragment: str) -> None:
    r = http.post(path, **kw)
    assert r.status_code == status, r.text
    assert fragment in r.text, r.text


def test_a_body_over_the_limits_is_413(models: Path, http: TestClient) -> None:
    # The route's own limit (32 MiB) answers before the body is read.
    r = http.post(REC, content=b"\0" * (32 * 2**20 + 1),
                  headers={"Content-Type": "application/octet-stream"})
    assert r.status_code == 413
    # A service started with a lower limit keeps it on this route too.
    with TestClient(create_app(ServiceConfig(models=models, max_body_bytes=64 * 1024))) as small:
        r = small.post(REC, content=b"\0" * (100 * 1024),
                       headers={"Content-Type": "application/octet-stream"})
        assert r.status_code == 413 and "65536" in r.text
        r = small.post(REC, json=_body(5000))  # about 200 kB of JSON
        assert r.status_code == 413


def test_the_routes_are_documented_with_both_formats_and_the_grammar(http: TestClient) -> None:
    from services.api.bodies import ANGLES

    assert ANGLES == tuple(ANGLE_NAMES)
    paths = http.get("/openapi.json").json()["paths"]
    ops = {r: paths[f"/v1/models/{{name}}/{r}"]["post"]
           for r in ("generate", "recognize", "command", "coefficient")}
    assert all(op["summary"] and op["description"] and op["tags"] == ["boxes"]
               for op in ops.values())
    assert set(ops["generate"]["responses"]["200"]["content"]) == {"application/json",
                                                                   "text/csv"}
    assert set(ops["recognize"]["requestBody"]["content"]) == {"application/json",
                                                               "application/octet-stream"}
    assert {"413", "415", "422", "404", "409"} <= set(ops["recognize"]["responses"])
    assert GRAMMAR.splitlines()[-1] in ops["command"]["description"]


def test_the_boxes_routes_answer_as_documented_under_fuzzing(models: Path) -> None:
    # against a boxes model, so the bodies reach the mixing, the HMM fits and the regression
    app = create_app(ServiceConfig(models))
    assert fuzz(app, max_examples=10, select=lambda op: "boxes" in (op.tags or []),
                path_parameters={"name": "boxes"}) == 4


def _estimated_size_table(model: Path) -> str:
    """A size effects table kept in ``model``: each mixture's box length by forward
    kinematics of its motion (what the measured table's search starts from), not measured
    on the robot (45 executions, ~25 s). Both runs below read the same table, which is all
    their comparison needs."""
    from learning.arm_kinematics import grasp_estimate
    from learning.effects import EffectTable
    from services.app.boxes import EFFECT_COEFFICIENTS, EFFECT_FILES
    from services.app.store import DEFAULT_STORE
    from services.controller.boxes import generate_motion

    loaded = DEFAULT_STORE.load(model, "boxes")
    sizes = []
    for c in EFFECT_COEFFICIENTS:
        coeffs = dict.fromkeys(loaded.primitives, 0.0)
        coeffs["small"], coeffs["big"] = c, 1.0 - c
        sizes.append(100.0 * grasp_estimate(generate_motion(loaded, coeffs).angles)[
            "box_length_m"])
    table = EffectTable(("small", "big"), np.asarray(EFFECT_COEFFICIENTS), np.asarray(sizes))
    kept = model / "effects" / EFFECT_FILES["size"]
    kept.parent.mkdir(exist_ok=True)
    kept.write_text(table.to_csv())
    return kept.read_text()


def test_run_boxes_with_the_model_on_a_service_lifts_as_the_in_process_run(
        trained_mimesis: TrainedMimesis, procs: Procs, tmp_path: Path) -> None:
    models = tmp_path / "models"
    model = _copy_model(trained_mimesis.model, models / "boxes")
    _copy_model(trained_mimesis.model, models / "bare")
    table = _estimated_size_table(model)
    url = start_service(procs, models)
    sizes = sorted(float(r.split(",")[2]) for r in table.splitlines()[1:] if r.split(",")[2])
    size_m = f"{round(0.5 * (sizes[0] + sizes[-1]), 1) / 100:.4f}"
    here = call_cli("run", "boxes", "--model", str(model), "--size", size_m, "--seed", "1",
                    "--json")
    assert here.returncode in (0, 1), here.stderr
    remote = call_cli("run", "boxes", "--api", url, "--model", "boxes", "--size", size_m,
                      "--seed", "1", "--json")
    assert remote.returncode == here.returncode, remote.stderr
    got, want = json.loads(remote.stdout), json.loads(here.stdout)
    assert got == want  # the same mixture, motion and run, to the last bit
    assert want["success"] and 0.0 < want["coefficients"]["small"] < 1.0
    assert math.isclose(sum(want["coefficients"].values()), 1.0)
    bare = call_cli("run", "boxes", "--api", url, "--model", "bare", "--size", size_m)
    assert bare.returncode == 2
    line = last_line(bare.stderr)
    assert "keeps no size effects table" in line and "pbdlab boxes effects" in line
