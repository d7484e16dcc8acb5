"""The models the service serves: one model folder per name under the models root.

A scan reads every folder's manifest and loads the model through the store (manifest and
npz only, every array's sha256 checked; never a pickle). A model's version is the sha256 of
its ``arrays.npz``: a folder replaced on disk is a new version at the next scan, and what
was loaded before stays alive for whoever holds it (an open control session). A folder that
does not load is listed with its error and served to nobody; one that loaded at the scan
before (a file changed in place, a copy half done) is refused in one line (``refused``, and
a warning in the log) while its last good version goes on being served. The ``arrays.npz``
file's sha256 is checked against the manifest at every scan: the store's cache, keyed by
the manifest's sha256, would otherwise hand back the old arrays for a tampered file. Requests
read the last scan's table, never the disk.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from learning.errors import PbdlabError
from services.api.bodies import NAME_RE
from services.app.store import ModelStore, read_manifest
from services.trainer.artifact import ARRAYS, MANIFEST, ArtifactError, file_sha256

__all__ = ["Entry", "NotFound", "Registry", "WrongKind", "check_name", "inside"]

log = logging.getLogger(__name__)


class NotFound(PbdlabError):
    """No such model, dataset, session or job (404)."""


class WrongKind(PbdlabError):
    """A model of another kind than the route serves, or one that does not load (409)."""


def check_name(name: str, what: str) -> str:
    """A model, dataset or job name: letters, digits, ``_ . -``, not starting with a dot."""
    if not NAME_RE.match(name):
        raise NotFound(f"{what} {name!r}: not a valid name (letters, digits, _ . -; not "
                       f"starting with a dot)")
    return name


def inside(root: Path, name: str, what: str) -> Path:
    """``root/name``, refused unless it resolves inside ``root``."""
    check_name(name, what)
    root = root.resolve()
    path = (root / name).resolve()
    if path.parent != root:
        raise NotFound(f"{what} {name!r}: not inside {root}")
    return path


# What each kind takes and gives, with units (GET /v1/models).
SIGNATURES: dict[str, dict[str, Any]] = {
    "grasp": {
        "routes": ["plan"],
        "inputs": {"pose": {"x": "m", "y": "m", "z": "m", "qw": "1", "qx": "1", "qy": "1",
                            "qz": "1"}},
        "outputs": {"pose": {"x": "m", "y": "m", "z": "m", "qw": "1", "qx": "1", "qy": "1",
                             "qz": "1"},
                    "fingers": "rad", "component": "index", "membership": "1",
                    "projected": "bool"}},
    "bottle": {
        "routes": ["sessions", "sessions/{id}/step"],
        "inputs": {"state": {"displacement": "rad", "torque": "N·m", "grip": "N"}},
        "outputs": {"command": {"torque": "N·m", "grip": "N"}, "responsibilities": "1",
                    "outside": "bool"}},
    "boxes": {
        "routes": ["generate", "recognize", "command", "coefficient"],
        "inputs": {"mix": {"<primitive>": "mixing coefficient, 1"}},
        "outputs": {"motion": "rad per arm angle, one row per frame", "t_s": "s"}},
}


@dataclass
class Entry:
    """One model folder as the last scan found it."""

    name: str
    path: Path
    kind: str | None
    version: str | None
    manifest: dict[str, Any] = field(default_factory=dict)
    model: Any = None
    error: str | None = None
    refused: str | None = None  # why the folder on disk was refused; this is its last good

    def describe(self) -> dict[str, Any]:
        m = self.manifest
        out: dict[str, Any] = {"name": self.name, "kind": self.kind, "version": self.version,
                               "ready": self.error is None, "created": m.get("created"),
                               "trained_on": m.get("trained_on", []),
                               "parameters": m.get("parameters", {}),
                               "metrics": m.get("metrics", {})}
        if self.error is not None:
            out["error"] = self.error
        if self.refused is not None:
            out["refused"] = self.refused
        if self.kind in SIGNATURES:
            out.update(SIGNATURES[self.kind])
        if self.kind == "bottle" and self.model is not None:
            out["modules"] = list(self.model.controller.names_)
        elif self.kind == "boxes" and self.model is not None:
            out["primitives"] = list(self.model.primitives)
        elif self.kind == "grasp" and self.model is not None:
            out["object"] = self.model.object_spec
        return out


def _check_arrays(folder: Path, version: str | None) -> None:
    """The arrays file is the one the manifest names (the store's loaders check this too,
    but only when its cache misses)."""
    path = folder / ARRAYS
    if not path.is_file():
        raise ArtifactError(f"{path}: missing; the model folder is incomplete")
    if file_sha256(path) != version:
        raise ArtifactError(f"{path}: sha256 differs from {MANIFEST}; the file was changed")


class Registry:
    """The table of models under ``root``; :meth:`scan` replaces it as a whole."""

    def __init__(self, root: Path, store: ModelStore | None = None) -> None:
        self.root = Path(root).resolve()
        self.store = store or ModelStore()
        self._entries: dict[str, Entry] = {}
        self._lock = threading.Lock()
        self.scans = 0

    def scan(self) -> dict[str, Entry]:
        """Read every model folder again; returns the new table."""
        found: dict[str, Entry] = {}
        folders = sorted(p for p in self.root.iterdir() if p.is_dir()) \
            if self.root.is_dir() else []
        with self._lock:
            before = dict(self._entries)
        for path in folders:
            if not NAME_RE.match(path.name):  # hidden: a folder being written, a job's
                continue
            entry = self._load(path)
            last = before.get(path.name)
            if entry.error is not None and last is not None and last.model is not None:
                log.warning("model %r: %s; version %s goes on being served", path.name,
                            entry.error, last.version)
                entry = dataclasses.replace(last, refused=entry.error)
            found[path.name] = entry
        with self._lock:
            self._entries = found
            self.scans += 1
        return found

    def _load(self, path: Path) -> Entry:
        try:
            manifest = read_manifest(path)
        except PbdlabError as exc:
            return Entry(path.name, path, None, None, error=str(exc))
        kind = manifest.get("kind")
        version = manifest.get("files", {}).get(ARRAYS) if isinstance(
            manifest.get("files"), dict) else None
        entry = Entry(path.name, path, kind if isinstance(kind, str) else None,
                      str(version) if version else None, manifest)
        try:
            _check_arrays(path, entry.version)
            entry.model = self.store.load(path)
        except (PbdlabError, OSError, ValueError, KeyError) as exc:
            entry.error = str(exc)
        return entry

    def entries(self) -> list[Entry]:
        with self._lock:
            return list(self._entries.values())

    def get(self, name: str, kind: str | None = None, *, ready: bool = True) -> Entry:
        """The entry ``name``; 404 if there is none, 409 if of another kind or (``ready``)
        one that does not load."""
        check_name(name, "model")
        with self._lock:
            entry = self._entries.get(name)
        if entry is None:
            raise NotFound(f"model {name!r}: not in the registry (GET /v1/models lists them; "
                           f"POST /v1/models/reload rescans {self.root})")
        if ready and entry.error is not None:
            raise WrongKind(f"model {name!r} does not load: {entry.error}")
        if kind is not None and entry.kind != kind:
            raise WrongKind(f"model {name!r} is a {entry.kind} model; this route takes a "
                            f"{kind} model")
        return entry
