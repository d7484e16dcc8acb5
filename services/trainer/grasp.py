"""``pbdlab train grasp`` and ``plan grasp``: grasp GMMs as model folders (thesis ch. 3).

A grasp model folder (:mod:`services.trainer.artifact`, kind ``grasp``) holds the
:class:`learning.grasp.GraspModel` arrays, the object it was trained on, the sha256 of the
hand URDF the grasps were generated with (a model for another hand is refused), the
training set's size and mean Ferrari–Canny ε, and the BIC/CV curves.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from learning.errors import PbdlabError
from learning.grasp import GraspModel
from services.sim.hand import hand_sha256  # imports no pybullet (which prints)
from services.trainer.artifact import ArtifactError, FittedModel, file_sha256, read_artifact

if TYPE_CHECKING:  # the dataset reader imports pybullet, which prints on import
    from services.sim.grasp.data import GraspDataset

__all__ = ["GRASP_KIND", "GraspModelFile", "load_grasp_model",
           "train_grasp"]

GRASP_KIND = "grasp"
GRASP_VERSION = 1


@dataclass(frozen=True, eq=False)
class GraspModelFile:
    """A loaded grasp model and its manifest."""

    path: Path
    manifest: dict[str, Any]
    model: GraspModel

    @property
    def object_spec(self) -> dict[str, Any]:
        return dict(self.manifest["object"])


def train_grasp(data: Path, out: Path, *, seed: int = 0, n_components: int | None = None,
                sigma: float = 1.0,
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Fit a grasp GMM on the dataset folder ``data`` (``pbdlab sim grasps``); write ``out``.

    ``sigma`` is the membership cut-off in standard deviations that planning projects onto
    (Eqs. 3.13–3.17; the thesis' 1).
    """
    if not sigma > 0:
        raise PbdlabError(f"sigma must be > 0, got {sigma}")
    from services.sim.grasp.data import read_dataset

    tick = progress or (lambda _s: None)
    data = Path(data)
    if not (data / "manifest.json").is_file() or not (data / "arrays.npz").is_file():
        raise PbdlabError(f"{data}: not a grasp dataset (needs manifest.json and arrays.npz; "
                          f"make one with pbdlab sim grasps)")
    try:
        ds = read_dataset(data)
        manifest = json.loads((data / "manifest.json").read_text())
    except (KeyError, ValueError, OSError) as exc:
        raise PbdlabError(f"{data}: cannot read the grasp dataset ({exc})") from None
    if manifest.get("hand_urdf_sha256") != hand_sha256():
        raise PbdlabError(f"{data}: generated for another hand (hand URDF sha256 differs)")
    if ds.n_kept < 20:
        raise PbdlabError(f"{data}: {ds.n_kept} force-closure grasps; too few to learn from")
    tick(f"read {ds.n_kept} grasps of {ds.spec.name}")
    trained_on = [{"file": str(data / "arrays.npz"), "sha256": file_sha256(data / "arrays.npz")}]
    fitted = fit_grasp(ds, trained_on, seed=seed, n_components=n_components, sigma=sigma,
                       progress=tick)
    fitted.write(Path(out))
    tick(f"wrote {out}")
    return fitted.report


def fit_grasp(ds: GraspDataset, trained_on: list[dict[str, str]], *, seed: int = 0,
              n_components: int | None = None, sigma: float = 1.0,
              progress: Callable[[str], None] | None = None) -> FittedModel:
    """The grasp GMM of a dataset in memory (``trained_on``: its files and sha256)."""
    tick = progress or (lambda _s: None)
    t0 = time.perf_counter()
    X = ds.features()
    model = GraspModel(n_components, sigma=sigma, random_state=seed).fit(X)
    fit_s = time.perf_counter() - t0
    tick(f"fitted K={model.n_components_} in {fit_s:.1f} s")
    sel = model.selection_
    report: dict[str, Any] = {
        "object": ds.spec.to_dict(), "object_name": ds.spec.name,
        "training_size": ds.n_kept, "components": model.n_components_,
        "training_quality_mean": float(np.mean(ds.epsilon)),
        "fit_s": fit_s,
    }
    if sel is not None:
        report["selection"] = {"candidates": sel.candidates.tolist(), "bic": sel.bic.tolist(),
                               "cv_mean_loglik": sel.cv_mean.tolist(),
                               "bic_choice": sel.n_components, "cv_best": sel.cv_best,
                               "cv_agrees": sel.cv_agrees}
    info = {"trained_on": trained_on,
            "object": ds.spec.to_dict(), "hand_urdf_sha256": hand_sha256(),
            "parameters": {"seed": seed, "n_components": n_components, "sigma": sigma},
            "metrics": {k: v for k, v in report.items() if k != "selection"}}
    return FittedModel(GRASP_KIND, GRASP_VERSION, model.to_arrays(), info, report)


def load_grasp_model(folder: Path) -> GraspModelFile:
    """Load a grasp model folder; refuse one made for another hand, naming the file."""
    art = read_artifact(Path(folder), kind=GRASP_KIND, version=GRASP_VERSION)
    if art.manifest.get("hand_urdf_sha256") != hand_sha256():
        raise ArtifactError(f"{Path(folder) / 'manifest.json'}: trained for another hand (hand "
                            f"URDF sha256 differs from this pbdlab's)")
    try:
        model = GraspModel.from_arrays(art.arrays)
    except (KeyError, ValueError) as exc:
        raise ArtifactError(f"{Path(folder) / 'arrays.npz'}: {exc}") from None
    return GraspModelFile(Path(folder), art.manifest, model)
