"""Model artifacts: a folder with ``manifest.json`` and ``arrays.npz``; never a pickle.

The manifest names the kind and format version, when and from what the model was trained
(recordings with their sha256), its parameters and metrics, and the sha256 of every array
(over dtype, shape and bytes) and of ``arrays.npz`` itself. Loading checks all of it and
refuses, naming the file, a missing file, another kind or version, or an array that is not
what was written. ``numpy.load`` runs with ``allow_pickle=False``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from learning.errors import PbdlabError

__all__ = ["Artifact", "ArtifactError", "FittedModel", "array_sha256", "file_sha256",
           "read_artifact", "write_artifact"]

MANIFEST = "manifest.json"
ARRAYS = "arrays.npz"


class ArtifactError(PbdlabError):
    """A model folder that cannot be loaded: missing file, wrong kind or version, tampered."""


@dataclass(frozen=True, eq=False)
class Artifact:
    """A loaded model: its manifest (JSON) and its arrays."""

    path: Path
    manifest: dict[str, Any]
    arrays: dict[str, np.ndarray]


def array_sha256(a: np.ndarray) -> str:
    """sha256 over an array's dtype, shape and C-ordered bytes."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def file_sha256(path: Path) -> str:
    """sha256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(eq=False)
class FittedModel:
    """A model fitted in memory, ready to be written as a model folder: its arrays, the
    manifest's ``info``, its report (written as JSON at ``report_name``) and other files."""

    kind: str
    version: int
    arrays: dict[str, np.ndarray]
    info: dict[str, Any]
    report: dict[str, Any]
    report_name: str = "report.json"
    files: dict[str, bytes] = field(default_factory=dict)

    def write(self, folder: Path) -> Path:
        """The model folder, written atomically."""
        report = (json.dumps(self.report, indent=1) + "\n").encode()
        return write_artifact(Path(folder), kind=self.kind, version=self.version,
                              arrays=self.arrays, info=self.info,
                              extra_files={self.report_name: report, **self.files})


def write_artifact(folder: Path, *, kind: str, version: int, arrays: dict[str, np.ndarray],
                   info: dict[str, Any], extra_files: dict[str, bytes] | None = None) -> Path:
    """Write the artifact into ``folder`` (created or replaced as a whole, atomically).

    ``info`` joins the manifest (trained_on, parameters, metrics, ...). ``extra_files``
    (name → bytes) are written beside it, e.g. a report.
    """
    folder = Path(folder)
    for name, a in arrays.items():
        if np.asarray(a).dtype == object:
            raise ArtifactError(f"array {name!r} has dtype object; it would need a pickle")
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private; a model folder is not
    try:
        payload: dict[str, Any] = {k: np.asarray(v) for k, v in arrays.items()}
        np.savez(tmp / ARRAYS, **payload)
        manifest = {
            "kind": kind,
            "version": version,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            **info,
            "arrays": {k: array_sha256(np.asarray(v)) for k, v in arrays.items()},
            "files": {ARRAYS: file_sha256(tmp / ARRAYS)},
        }
        for name, data in (extra_files or {}).items():
            target = tmp / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(folder, old)
            os.replace(tmp, folder)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def read_artifact(folder: Path, *, kind: str, version: int) -> Artifact:
    """Load and check an artifact written by :func:`write_artifact`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ArtifactError(f"{folder}: no such model folder")
    mpath, apath = folder / MANIFEST, folder / ARRAYS
    for p in (mpath, apath):
        if not p.is_file():
            raise ArtifactError(f"{p}: missing; the model folder is incomplete")
    try:
        manifest = json.loads(mpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{mpath}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise ArtifactError(f"{mpath}: expected a JSON object")
    if manifest.get("kind") != kind:
        raise ArtifactError(f"{mpath}: kind {manifest.get('kind')!r}, expected {kind!r}")
    if manifest.get("version") != version:
        raise ArtifactError(f"{mpath}: format version {manifest.get('version')!r}, this pbdlab "
                            f"reads version {version}; retrain the model")
    want_file = manifest.get("files", {}).get(ARRAYS)
    if want_file != file_sha256(apath):
        raise ArtifactError(f"{apath}: sha256 differs from {MANIFEST}; the file was changed")
    try:
        with np.load(apath, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError) as exc:
        raise ArtifactError(f"{apath}: cannot be read ({exc})") from None
    want = manifest.get("arrays", {})
    if set(want) != set(arrays):
        missing = sorted(set(want) - set(arrays))
        extra = sorted(set(arrays) - set(want))
        raise ArtifactError(f"{apath}: arrays differ from {MANIFEST} (missing {missing}, "
                            f"unexpected {extra})")
    for name, a in arrays.items():
        if array_sha256(a) != want[name]:
            raise ArtifactError(f"{apath}: array {name!r} does not match its sha256 in "
                                f"{MANIFEST}; the model was tampered with")
    return Artifact(folder, manifest, arrays)
