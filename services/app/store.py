"""Load any model folder by the ``kind`` in its manifest, and keep what was loaded.

A model folder is what ``pbdlab train bottle|grasp|boxes`` writes: ``manifest.json`` and
``arrays.npz`` (see :mod:`services.trainer.artifact`). :class:`ModelStore` reads the kind,
hands the folder to that skill's loader (which checks the version and every array's
sha256) and caches the result by the folder and the sha256 of its arrays, so a folder
replaced on disk is loaded again and a changed file is refused in one line.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from services.trainer.artifact import ARRAYS, MANIFEST, ArtifactError

__all__ = ["DEFAULT_STORE", "KINDS", "ModelStore", "read_kind", "read_manifest"]


def _bottle(folder: Path) -> Any:
    from services.trainer.bottle import load_bottle_model

    return load_bottle_model(folder)


def _grasp(folder: Path) -> Any:
    from services.trainer.grasp import load_grasp_model

    return load_grasp_model(folder)


def _boxes(folder: Path) -> Any:
    from services.trainer.boxes import load_boxes_model

    return load_boxes_model(folder)


# kind → loader; each loader checks the version, the sha256 of every array and the hand.
KINDS: dict[str, Callable[[Path], Any]] = {"bottle": _bottle, "grasp": _grasp, "boxes": _boxes}


def read_manifest(folder: Path) -> dict[str, Any]:
    """The manifest of a model folder, or one line saying why there is none."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not folder.is_dir():
        raise ArtifactError(f"{folder}: no such model folder")
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise ArtifactError(f"{path}: missing; this is not a model folder (make one with "
                            f"pbdlab train)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: not a readable JSON manifest ({exc})") from None
    if not isinstance(manifest, dict):
        raise ArtifactError(f"{path}: expected a JSON object")
    return manifest


def read_kind(folder: Path) -> str:
    """The kind a model folder declares; one line if it is not one this pbdlab knows."""
    kind = read_manifest(folder).get("kind")
    if kind not in KINDS:
        raise ArtifactError(f"{Path(folder) / MANIFEST}: kind {kind!r} is not a pbdlab model "
                            f"(expected one of {', '.join(KINDS)})")
    return str(kind)


class ModelStore:
    """Loaded models by folder; thread-safe, so one store can serve concurrent requests."""

    def __init__(self) -> None:
        self._cache: dict[Path, tuple[str, Any]] = {}
        self._lock = threading.Lock()

    def load(self, folder: Path, kind: str | None = None) -> Any:
        """The model in ``folder``; with ``kind``, a folder of another kind is refused."""
        folder = Path(folder).resolve()
        found = read_kind(folder)
        if kind is not None and found != kind:
            raise ArtifactError(f"{folder / MANIFEST}: a {found} model, expected a {kind} "
                                f"model")
        version = str(read_manifest(folder).get("files", {}).get(ARRAYS))
        with self._lock:
            hit = self._cache.get(folder)
            if hit is not None and hit[0] == version:
                return hit[1]
        model = KINDS[found](folder)
        with self._lock:
            self._cache[folder] = (version, model)
        return model


# The store the CLI's commands share within one process.
DEFAULT_STORE = ModelStore()
