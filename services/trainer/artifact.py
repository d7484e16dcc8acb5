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
import math
import os
import shutil
import struct
import tempfile
import zipfile
import zlib
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from learning.errors import PbdlabError

__all__ = ["MANIFEST_FIELDS", "Artifact", "ArtifactError", "Field", "FittedModel",
           "array_sha256", "check_fields", "file_sha256", "load_manifest", "read_artifact",
           "write_artifact"]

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
    manifest = load_manifest(mpath)
    if manifest.get("kind") != kind:
        raise ArtifactError(f"{mpath}: kind {manifest.get('kind')!r}, expected {kind!r}")
    if manifest.get("version") != version:
        raise ArtifactError(f"{mpath}: format version {manifest.get('version')!r}, this pbdlab "
                            f"reads version {version}; retrain the model")
    check_fields(mpath, manifest, MANIFEST_FIELDS)
    if manifest["files"][ARRAYS] != file_sha256(apath):
        raise ArtifactError(f"{apath}: sha256 differs from {MANIFEST}; the file was changed")
    arrays = _load_npz(apath)
    want = manifest["arrays"]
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


def load_manifest(path: Path) -> dict[str, Any]:
    """``manifest.json`` parsed, or one line saying why it cannot be."""
    try:
        manifest = json.loads(path.read_bytes())
    except FileNotFoundError:
        raise ArtifactError(f"{path}: missing; this is not a model folder (make one with "
                            f"pbdlab train)") from None
    except OSError as exc:
        raise ArtifactError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError
        why = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
        raise ArtifactError(f"{path}: not valid JSON ({why})") from None
    if not isinstance(manifest, dict):
        raise ArtifactError(f"{path}: expected a JSON object, found {type(manifest).__name__}")
    return manifest


# A manifest field: its path of keys, the JSON types it may hold (bool is not a number
# here), whether it must be there, and for an object or array the type of its values.
Field = tuple[tuple[str, ...], tuple[type, ...], bool, tuple[type, ...] | None]

# What every manifest holds; each kind's loader reads more (services/app/store.py).
MANIFEST_FIELDS: tuple[Field, ...] = (
    (("kind",), (str,), True, None),
    (("version",), (int,), True, None),
    (("created",), (str,), False, None),
    (("trained_on",), (list,), False, None),
    (("parameters",), (dict,), False, None),
    (("metrics",), (dict,), False, None),
    (("arrays",), (dict,), True, (str,)),
    (("files",), (dict,), True, (str,)),
    (("files", ARRAYS), (str,), True, None),
)

_JSON_NAMES = {str: "a string", int: "an integer", float: "a number", dict: "an object",
               list: "an array", bool: "true or false"}


def check_fields(path: Path, manifest: dict[str, Any], fields: tuple[Field, ...]) -> None:
    """Refuse, naming the field, a manifest whose ``fields`` are missing or of another type.

    The manifest is not signed (only the arrays are), so an edited one is caught here
    instead of deep inside a loader.
    """
    for keys, types, required, items in fields:
        value: Any = manifest
        for k in keys:
            value = value.get(k) if isinstance(value, dict) else None
        where = ".".join(keys)
        if value is None:
            if required:
                raise ArtifactError(f"{path}: {where} missing")
            continue
        if not _is(value, types):
            raise ArtifactError(f"{path}: {where} must be {_names(types)}, found "
                                f"{_short(value)}")
        if items is not None:
            values = value.values() if isinstance(value, dict) else value
            bad = next((v for v in values if not _is(v, items)), None)
            if bad is not None or (isinstance(value, dict) and not all(
                    isinstance(k, str) for k in value)):
                raise ArtifactError(f"{path}: every entry of {where} must be "
                                    f"{_names(items)}, found {_short(bad)}")


def _is(value: Any, types: tuple[type, ...]) -> bool:
    if isinstance(value, bool):
        return bool in types
    if isinstance(value, float) and float in types:
        return np.isfinite(value)
    return isinstance(value, types)


def _names(types: tuple[type, ...]) -> str:
    return " or ".join(_JSON_NAMES.get(t, t.__name__) for t in types)


def _short(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


# What a damaged .npz raises while it is read: zipfile's own errors, a cut member (EOF), a
# bad deflate stream (zlib), a compression or encryption it does not read.
_NPZ_DAMAGE = (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error, struct.error,
               NotImplementedError, RuntimeError)
_DEFLATE_RATIO = 1100  # deflate cannot expand more than ~1032:1


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    """The arrays of ``path``, never unpickling; each member's header is checked first so
    that a damaged one cannot claim more memory than the file holds."""
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                _check_member(path, zf, info)
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except ArtifactError:
        raise
    except _NPZ_DAMAGE as exc:
        raise ArtifactError(f"{path}: cannot be read ({type(exc).__name__}: "
                            f"{str(exc) or 'damaged'})") from None


def _check_member(path: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> None:
    name = info.filename
    if info.file_size > _DEFLATE_RATIO * info.compress_size + (1 << 20):
        raise ArtifactError(f"{path}: member {name!r} claims {info.file_size} bytes from "
                            f"{info.compress_size}; the file is damaged")
    with zf.open(info) as f:
        try:
            major, _minor = np.lib.format.read_magic(f)
        except ValueError:
            raise ArtifactError(f"{path}: member {name!r} is not a .npy array") from None
        read = np.lib.format.read_array_header_1_0 if major == 1 \
            else np.lib.format.read_array_header_2_0
        shape, _fortran, dtype = read(f)
    if dtype.hasobject:
        raise ArtifactError(f"{path}: array {name!r} has dtype object; it would need a pickle, "
                            f"which pbdlab never loads")
    size = math.prod(shape) * dtype.itemsize
    if size > info.file_size:
        raise ArtifactError(f"{path}: array {name!r} claims shape {shape} ({size} bytes) in "
                            f"{info.file_size} bytes; the file is damaged")
