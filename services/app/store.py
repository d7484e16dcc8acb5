"""Load any model folder by the ``kind`` in its manifest, and keep what was loaded.

A model folder is what ``pbdlab train bottle|grasp|boxes`` writes: ``manifest.json`` and
``arrays.npz`` (see :mod:`services.trainer.artifact`). :class:`ModelStore` reads the kind,
hands the folder to that skill's loader (which checks the version and every array's
sha256) and caches the result by the folder and the sha256 of its arrays, so a folder
replaced on disk is loaded again and a changed file is refused in one line.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from services.trainer.artifact import (
    ARRAYS,
    MANIFEST,
    MANIFEST_FIELDS,
    ArtifactError,
    Field,
    check_fields,
    load_manifest,
)

__all__ = ["DEFAULT_STORE", "KINDS", "KIND_FIELDS", "ModelStore", "read_kind", "read_manifest"]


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

# kind → the manifest fields its loader and its use cases read (services/trainer/<kind>.py,
# services/app/<kind>.py, the registry's model list), checked before the loader runs.
KIND_FIELDS: dict[str, tuple[Field, ...]] = {
    "bottle": ((("modules",), (list,), False, None),),
    "grasp": ((("object",), (dict,), True, None),
              (("hand_urdf_sha256",), (str,), True, None)),
    "boxes": ((("primitives",), (list,), True, (str,)),
              (("labels",), (dict,), False, (str,)),
              (("parameters",), (dict,), True, None),
              (("parameters", "n_states"), (int,), True, None),
              (("parameters", "rate_hz"), (int, float), False, None)),
}

# What a loader raises on arrays that passed their sha256 check (signed again after an
# edit) but are not the model's: wrong shapes, dtypes or values; the folder is refused.
_LOAD_DAMAGE = (KeyError, ValueError, TypeError, IndexError, AttributeError, ZeroDivisionError)


def read_manifest(folder: Path) -> dict[str, Any]:
    """The manifest of a model folder, or one line saying why there is none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ArtifactError(f"{folder}: no such model folder")
    return load_manifest(folder / MANIFEST)


def read_kind(folder: Path) -> str:
    """The kind a model folder declares; one line if it is not one this pbdlab knows."""
    return _kind(folder, read_manifest(folder))


def _kind(folder: Path, manifest: dict[str, Any]) -> str:
    kind = manifest.get("kind")
    if not isinstance(kind, str) or kind not in KINDS:
        raise ArtifactError(f"{Path(folder) / MANIFEST}: kind {kind!r} is not a pbdlab model "
                            f"(expected one of {', '.join(KINDS)})")
    return kind


class ModelStore:
    """Loaded models by folder; thread-safe, so one store can serve concurrent requests."""

    def __init__(self) -> None:
        self._cache: dict[Path, tuple[str, Any]] = {}
        self._lock = threading.Lock()

    def load(self, folder: Path, kind: str | None = None) -> Any:
        """The model in ``folder``; with ``kind``, a folder of another kind is refused."""
        folder = Path(folder).resolve()
        manifest = read_manifest(folder)
        found = _kind(folder, manifest)
        if kind is not None and found != kind:
            raise ArtifactError(f"{folder / MANIFEST}: a {found} model, expected a {kind} "
                                f"model")
        check_fields(folder / MANIFEST, manifest, MANIFEST_FIELDS + KIND_FIELDS[found])
        version = str(manifest["files"][ARRAYS])
        with self._lock:
            hit = self._cache.get(folder)
            if hit is not None and hit[0] == version:
                return hit[1]
        try:
            model = KINDS[found](folder)
        except _LOAD_DAMAGE as exc:
            raise ArtifactError(f"{folder}: the {found} model does not load from its arrays "
                                f"({type(exc).__name__}: {_one_line(exc)})") from None
        with self._lock:
            self._cache[folder] = (version, model)
        return model


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or "no message"
    return text if len(text) <= 200 else text[:197] + "..."


# The store the CLI's commands share within one process.
DEFAULT_STORE = ModelStore()
