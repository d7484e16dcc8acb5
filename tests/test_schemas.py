"""The committed protobuf modules match their .proto sources, and the codec helpers hold."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import schemas

SCHEMAS = Path(schemas.__file__).parent


def test_committed_pb2_modules_match_a_fresh_generation(tmp_path):
    protos = sorted(SCHEMAS.glob("*.proto"))
    assert {p.stem for p in protos} >= {"force_torque", "tactile", "skeleton", "joint_angles",
                                        "session", "robot"}
    subprocess.run([sys.executable, "-m", "grpc_tools.protoc", f"-I{SCHEMAS}",
                    f"--python_out={tmp_path}", f"--pyi_out={tmp_path}",
                    *map(str, protos)], check=True)
    for fresh in sorted(tmp_path.iterdir()):
        committed = SCHEMAS / fresh.name
        assert committed.exists(), f"{fresh.name} is generated but not committed"
        assert committed.read_text() == fresh.read_text(), f"{fresh.name} is stale: regenerate"


def test_every_sensor_message_carries_stamp_and_sequence():
    for cls in (schemas.ForceTorque, schemas.TactileFrame, schemas.SkeletonFrame,
                schemas.JointAngles, schemas.SessionEvent, schemas.RobotCommand,
                schemas.RobotState):
        names = {f.name for f in cls.DESCRIPTOR.fields}
        assert {"stamp_ns", "seq"} <= names, cls.DESCRIPTOR.full_name


def test_attachment_round_trip_and_wrong_size():
    assert schemas.unpack_attachment(schemas.pack_attachment(7, -5)) == (7, -5)
    with pytest.raises(ValueError, match="16-byte"):
        schemas.unpack_attachment(b"short")


def test_encoding_names_the_schema():
    enc = schemas.encoding_for(schemas.FrameTransform)
    assert schemas.parse_encoding(enc) == ("application/protobuf", "foxglove.FrameTransform")
    assert schemas.message_type("foxglove.FrameTransform") is schemas.FrameTransform
    assert schemas.message_type("nope.Nope") is None
