"""Model artifacts: manifest + npz, checked on load, refused with the file named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.trainer.artifact import ArtifactError, read_artifact, write_artifact


def _write(folder: Path) -> dict[str, np.ndarray]:
    arrays = {"a": np.arange(6.0).reshape(2, 3), "names": np.array(["x", "yz"])}
    write_artifact(folder, kind="test", version=1, arrays=arrays,
                   info={"parameters": {"k": 2}}, extra_files={"report/r.txt": b"hi"})
    return arrays


def test_round_trip_keeps_arrays_and_manifest(tmp_path: Path) -> None:
    arrays = _write(tmp_path / "m")
    got = read_artifact(tmp_path / "m", kind="test", version=1)
    assert got.manifest["parameters"] == {"k": 2}
    assert np.array_equal(got.arrays["a"], arrays["a"])
    assert got.arrays["names"].tolist() == ["x", "yz"]
    assert (tmp_path / "m" / "report" / "r.txt").read_bytes() == b"hi"


def test_rewrite_replaces_the_folder_whole(tmp_path: Path) -> None:
    _write(tmp_path / "m")
    (tmp_path / "m" / "stale.txt").write_text("old")
    _write(tmp_path / "m")
    assert not (tmp_path / "m" / "stale.txt").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["m"]


def test_missing_file_is_named(tmp_path: Path) -> None:
    _write(tmp_path / "m")
    (tmp_path / "m" / "arrays.npz").unlink()
    with pytest.raises(ArtifactError, match=r"arrays\.npz: missing"):
        read_artifact(tmp_path / "m", kind="test", version=1)


def test_wrong_version_and_kind_are_refused(tmp_path: Path) -> None:
    _write(tmp_path / "m")
    with pytest.raises(ArtifactError, match=r"manifest\.json: format version 1"):
        read_artifact(tmp_path / "m", kind="test", version=2)
    with pytest.raises(ArtifactError, match=r"manifest\.json: kind 'test', expected 'mosaic'"):
        read_artifact(tmp_path / "m", kind="mosaic", version=1)


def test_tampered_array_is_refused(tmp_path: Path) -> None:
    _write(tmp_path / "m")
    np.savez(tmp_path / "m" / "arrays.npz", a=np.zeros((2, 3)), names=np.array(["x", "yz"]))
    with pytest.raises(ArtifactError, match=r"arrays\.npz: sha256 differs"):
        read_artifact(tmp_path / "m", kind="test", version=1)
    # even with the file hash updated, the array's own hash gives it away
    manifest_path = tmp_path / "m" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    from services.trainer.artifact import file_sha256

    manifest["files"]["arrays.npz"] = file_sha256(tmp_path / "m" / "arrays.npz")
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(ArtifactError, match=r"array 'a' does not match its sha256"):
        read_artifact(tmp_path / "m", kind="test", version=1)


def test_object_arrays_are_never_written(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="dtype object"):
        write_artifact(tmp_path / "m", kind="t", version=1,
                       arrays={"bad": np.array([{}, 1], dtype=object)}, info={})
