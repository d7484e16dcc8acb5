"""``pbdlab train grasp`` and ``plan grasp``: grasp GMMs as model folders (thesis ch. 3).

A grasp model folder (:mod:`services.trainer.artifact`, kind ``grasp``) holds the
:class:`learning.grasp.GraspModel` arrays, the object it was trained on, the sha256 of the
hand URDF the grasps were generated with (a model for another hand is refused), the
training set's size and mean Ferrari–Canny ε, and how the number of Gaussians and the
cut-off were chosen.

**Choosing K and σ by planning success.** The thesis picks K by BIC checked by 5-fold CV,
then sets K by hand ("after empirical testing", Fig. 3-4: 15–55 in Tables 3.1 and 3.3) and σ
by the success rate of the plans (§3.2.3: 85 % at 1 σ, 64 % at 3 σ). BIC alone chooses far
too few Gaussians here (6 on 4,334 cylinder grasps: 3 % of the plans force closure), so the
trainer measures what the choice is for: each candidate K is fitted on the grasps, plans
``VALIDATION_QUERIES`` random starting poses (§3.3's distribution, drawn from a stream of its
own, never the bench's) at each candidate σ, and every plan is executed in the grasp world;
the (K, σ) whose plans are most often force closure wins (ties: the larger σ, then the
fewer Gaussians). ``select="bic"`` keeps the thesis' BIC rule.
"""

from __future__ import annotations

import copy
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

COMPONENT_CANDIDATES = (10, 20, 30, 40, 55)  # the thesis' range, Tables 3.1 and 3.3
SIGMA_CANDIDATES = (1.0, 0.5, 0.25)
VALIDATION_QUERIES = 200
_VALIDATION_STREAM = 0x5E1EC7  # the validation queries' rng stream: (seed, this)
_MIN_PER_COMPONENT = 15  # grasps per Gaussian a candidate K needs (13-D full covariances)
BOUNDARY_GRASPS = 10  # σ-boundary grasps executed per component
KEEP_RATE = 0.8  # a component is kept when this share of them are force closure
SELECTIONS = ("planning", "bic")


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
                sigma: float | None = None, select: str = "planning", jobs: int = 2,
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Fit a grasp GMM on the dataset folder ``data`` (``pbdlab sim grasps``); write ``out``.

    ``n_components`` and ``sigma`` (the membership cut-off in standard deviations that
    planning projects onto, Eqs. 3.13–3.17) fix what they name; what is left ``None`` is
    chosen by ``select`` (module doc; with ``"bic"`` an unset σ is the thesis' 1).
    """
    if sigma is not None and not sigma > 0:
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
                       select=select, jobs=jobs, progress=tick)
    fitted.write(Path(out))
    tick(f"wrote {out}")
    return fitted.report


def fit_grasp(ds: GraspDataset, trained_on: list[dict[str, str]], *, seed: int = 0,
              n_components: int | None = None, sigma: float | None = None,
              select: str = "planning", jobs: int = 2,
              components: tuple[int, ...] = COMPONENT_CANDIDATES,
              sigmas: tuple[float, ...] = SIGMA_CANDIDATES,
              queries: int = VALIDATION_QUERIES,
              progress: Callable[[str], None] | None = None) -> FittedModel:
    """The grasp GMM of a dataset in memory (``trained_on``: its files and sha256); K and σ
    as :func:`train_grasp` says, ``components``/``sigmas``/``queries`` the planning scan's."""
    if select not in SELECTIONS:
        raise PbdlabError(f"select must be one of {', '.join(SELECTIONS)}, got {select!r}")
    tick = progress or (lambda _s: None)
    t0 = time.perf_counter()
    X = ds.features()
    scan: dict[str, Any] | None = None
    if select == "planning" and (n_components is None or sigma is None):
        ks = (n_components,) if n_components is not None else components
        model, scan = _select_by_planning(ds, ks, (sigma,) if sigma is not None else sigmas,
                                          queries=queries, seed=seed, jobs=jobs, tick=tick)
    else:
        model = GraspModel(n_components, sigma=1.0 if sigma is None else sigma,
                           random_state=seed).fit(X)
    fit_s = time.perf_counter() - t0
    tick(f"fitted K={model.n_components_}, σ={model.sigma:g} in {fit_s:.1f} s")
    sel = model.selection_
    report: dict[str, Any] = {
        "object": ds.spec.to_dict(), "object_name": ds.spec.name,
        "training_size": ds.n_kept, "components": model.n_components_,
        "sigma": float(model.sigma),
        "training_quality_mean": float(np.mean(ds.epsilon)),
        "fit_s": fit_s,
    }
    if sel is not None:
        report["selection"] = {"by": "bic", "candidates": sel.candidates.tolist(),
                               "bic": sel.bic.tolist(),
                               "cv_mean_loglik": sel.cv_mean.tolist(),
                               "bic_choice": sel.n_components, "cv_best": sel.cv_best,
                               "cv_agrees": sel.cv_agrees}
    if scan is not None:
        report["selection"] = scan
    info = {"trained_on": trained_on,
            "object": ds.spec.to_dict(), "hand_urdf_sha256": hand_sha256(),
            "parameters": {"seed": seed, "n_components": n_components, "sigma": sigma,
                           "select": select},
            "metrics": {k: v for k, v in report.items() if k != "selection"}}
    return FittedModel(GRASP_KIND, GRASP_VERSION, model.to_arrays(), info, report)


def _execute(ds: GraspDataset, plans: list[Any], jobs: int) -> np.ndarray:
    """Force closure (n,) bool of the grasps ``plans`` (each with position, quaternion_wxyz
    and theta rows), executed in the grasp world, all in one pool."""
    from services.sim.grasp.execute import execute_rows

    rows = execute_rows(ds.spec, np.concatenate([p.position for p in plans]),
                        np.concatenate([p.quaternion_wxyz for p in plans]),
                        np.concatenate([p.theta for p in plans]), mu=ds.params.mu,
                        n_edges=ds.params.n_edges, lift=False, jobs=jobs)
    out: np.ndarray = rows[:, 2] > 0
    return out


def _select_by_planning(ds: GraspDataset, components: tuple[int, ...],
                        sigmas: tuple[float, ...], *, queries: int, seed: int, jobs: int,
                        tick: Callable[[str], None]) -> tuple[GraspModel, dict[str, Any]]:
    """Fit each K; at each σ check every component on its σ boundary and drop those that
    fail; plan the validation queries with what is left and execute every plan; the model
    whose plans are most often force closure, and the scan (module doc)."""
    from services.sim.grasp.execute import query_poses

    X = ds.features()
    if len(components) == 1:  # asked for: the fit says if it cannot be
        ks = list(components)
    else:
        ks = sorted({k for k in components if k * _MIN_PER_COMPONENT <= len(X)}) \
            or [max(1, len(X) // _MIN_PER_COMPONENT)]
    rng = np.random.default_rng([seed, _VALIDATION_STREAM])
    Q = query_poses(ds.spec, queries, rng)
    candidates: list[GraspModel] = []
    for k in ks:
        fitted = GraspModel(k, random_state=seed).fit(X)
        for s in sigmas:
            m = copy.copy(fitted)
            m.sigma = s
            candidates.append(m)
        tick(f"fitted K={k} ({ks.index(k) + 1}/{len(ks)})")
    # Each component's σ-boundary grasps (where a projected query lands), executed: a
    # component that fails more than it holds is dropped before planning.
    boundary = [m.boundary_points(BOUNDARY_GRASPS, rng) for m in candidates]
    tick(f"checking {sum(len(b) for b in boundary)} boundary grasps of the components")
    fc = _execute(ds, [_at(m, b) for m, b in zip(candidates, boundary, strict=True)], jobs)
    pruned, kept = [], []
    start = 0
    for m, b in zip(candidates, boundary, strict=True):
        rate = fc[start:start + len(b)].reshape(m.n_components_, BOUNDARY_GRASPS).mean(axis=1)
        start += len(b)
        keep = rate >= KEEP_RATE
        if not keep.any():
            keep = rate == rate.max()
        pruned.append(m.pruned(keep))
        kept.append(int(keep.sum()))
    tick(f"executing {len(pruned) * queries} validation plans")
    ok = _execute(ds, [m.plan_batch(Q) for m in pruned], jobs)
    rate = ok.reshape(len(ks), len(sigmas), queries).mean(axis=2)
    # ties: the larger σ (nearer the thesis' 1), then the fewer Gaussians
    order = [(i, j) for j in np.argsort(sigmas)[::-1] for i in range(len(ks))]
    i, j = max(order, key=lambda ij: rate[ij])
    best = pruned[i * len(sigmas) + j]
    n_kept = kept[i * len(sigmas) + j]
    tick(f"chose K={ks[i]} ({n_kept} kept), σ={sigmas[j]:g}: {rate[i, j]:.0%} of {queries} "
         f"validation plans force closure")
    return best, {"by": "planning", "components": ks, "sigmas": list(sigmas),
                  "queries": queries, "boundary_grasps": BOUNDARY_GRASPS,
                  "keep_rate": KEEP_RATE, "force_closure_rate": rate.tolist(),
                  "kept": np.reshape(kept, (len(ks), len(sigmas))).tolist(),
                  "chosen": {"components": ks[i], "kept": n_kept, "sigma": sigmas[j],
                             "force_closure_rate": float(rate[i, j])}}


@dataclass(frozen=True)
class _Points:
    position: np.ndarray
    quaternion_wxyz: np.ndarray
    theta: np.ndarray


def _at(model: GraspModel, Q: np.ndarray) -> _Points:
    """The grasps at the points q (n, 9) themselves, θ by the model's GMR."""
    from learning.rotations import matrix_to_quat, o6_to_matrix

    return _Points(Q[:, :3], matrix_to_quat(o6_to_matrix(Q[:, 3:])), model.gmm_.predict(Q))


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
