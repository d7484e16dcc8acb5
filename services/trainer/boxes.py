"""Training the mimesis model from recorded box demonstrations (thesis ch. 5), and loading it.

``pbdlab train boxes DIR --out MODEL`` reads every ``*.raw.mcap`` in DIR (a Kinect stream
recorded by ``pbdlab collect boxes``), turns each skeleton into the 8 arm angles on a 30 Hz
grid, filters each demonstration at 1, 5 and 10 Hz (§5.3), fits one left-to-right HMM per
primitive on all its filtered demonstrations, and builds the proto-symbol space over the HMMs
(Bhattacharyya distances, MDS into 3-D). The number of states is chosen by 5-fold
cross-validation over demonstrations unless fixed.
"""

from __future__ import annotations

import contextlib
import logging
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from learning.arm_angles import ANGLE_NAMES
from learning.errors import PbdlabError
from learning.hmm import LeftToRightHMM
from learning.kinect_motion import KinectMotionError, skeleton_to_angles, training_motions
from learning.model_selection import select_n_states
from learning.protosymbols import ProtoSymbolSpace
from recorder.reading import read_recording
from services.sim.boxes.demonstration import BOX_TASKS
from services.trainer.artifact import ArtifactError, FittedModel, file_sha256, read_artifact

__all__ = ["BOXES_KIND", "BoxesModel", "Motion", "fit_hmm", "load_boxes_model", "read_motion",
           "train_boxes"]

BOXES_KIND = "boxes"
BOXES_VERSION = 1
RATE_HZ = 30.0
CUTOFFS_HZ = (1.0, 5.0, 10.0)
STATE_CANDIDATES = (4, 6, 8, 10, 12, 14)
THESIS_STATES = 10


class BoxesTrainError(PbdlabError):
    """Recordings that cannot be trained on."""


@dataclass(frozen=True)
class Motion:
    """One recorded demonstration as training data: its filtered versions (k, 8), rad."""

    path: Path
    setup: str
    primitive: str
    session_id: str
    versions: list[np.ndarray]


def read_motion(path: Path) -> Motion:
    """One raw recording's Kinect stream → filtered, trimmed arm-angle motions (§5.3)."""
    path = Path(path)
    try:
        rec = read_recording(path)
    except (PbdlabError, OSError) as exc:
        raise BoxesTrainError(f"{path}: {exc}") from None
    sk = rec.skeleton
    if sk is None or len(sk.stamp_ns) < 10:
        raise BoxesTrainError(f"{path}: no Kinect skeleton stream (or fewer than 10 frames)")
    session = rec.metadata.get("session", {})
    setup = session.get("setup") or path.name.split("_t")[0]
    task = BOX_TASKS.get(setup)
    primitive = task.primitive if task is not None else setup
    order = np.argsort(sk.stamp_ns, kind="stable")
    try:
        t, q = skeleton_to_angles(sk.stamp_ns[order], sk.position_m[order], sk.state[order],
                                  sk.joint_names, rate_hz=RATE_HZ)
        versions = training_motions(t, q, CUTOFFS_HZ)
    except KinectMotionError as exc:
        raise BoxesTrainError(f"{path}: {exc}") from None
    return Motion(path, setup, primitive, session.get("session_id", path.stem), versions)


@dataclass
class BoxesModel:
    """A loaded mimesis model: one HMM per primitive and the proto-symbol space over them."""

    folder: Path
    manifest: dict[str, Any]
    hmms: dict[str, LeftToRightHMM]
    labels: dict[str, str]
    space: ProtoSymbolSpace
    rate_hz: float

    @property
    def primitives(self) -> list[str]:
        return list(self.hmms)


@contextlib.contextmanager
def quiet_hmmlearn() -> Any:
    """hmmlearn logs "Model is not converging" for likelihood dips of ~1e-6 relative that
    the covariance floor causes; our own convergence flag is in the report."""
    log = logging.getLogger("hmmlearn.base")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            yield
    finally:
        log.setLevel(level)


def fit_hmm(sequences: Sequence[np.ndarray], n_states: int, seed: int) -> LeftToRightHMM:
    with quiet_hmmlearn():
        return LeftToRightHMM(n_states=n_states, random_state=seed).fit(list(sequences))


def _choose_states(by_primitive: dict[str, list[Motion]], seed: int
                   ) -> tuple[int, dict[str, Any]]:
    """One state count for all primitives (distances need equal counts): per primitive the
    5-fold CV choice over demonstrations (one-SE rule), then the largest of those, so no
    primitive is modelled with fewer states than its CV asks for."""
    report: dict[str, Any] = {}
    chosen = []
    for name, motions in by_primitive.items():
        # Folds over demonstrations: the three filtered versions of one stay together.
        folds = min(5, len(motions))
        seqs = [m.versions[1] for m in motions]  # the 5 Hz version stands for each
        if folds < 2:
            raise BoxesTrainError(f"primitive {name!r}: {len(motions)} demonstration(s); "
                                    f"cross-validation needs at least 2 (or fix n_states)")
        with quiet_hmmlearn():
            sel = select_n_states(seqs, STATE_CANDIDATES, folds=folds, random_state=seed)
        report[name] = {"candidates": [int(c) for c in sel.candidates],
                        "cv_mean_loglik_per_frame": [float(v) for v in sel.cv_mean],
                        "cv_se": [float(v) for v in sel.cv_se], "chosen": int(sel.chosen),
                        "best": int(sel.best), "folds": folds}
        chosen.append(int(sel.chosen))
    return max(chosen), report


def train_boxes(source: Path, out: Path, *, n_states: int | None = THESIS_STATES,
                  seed: int = 0, cross_validate: bool = True,
                  progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Train from the raw recordings in ``source``; write the model folder ``out``.

    ``n_states`` None takes the cross-validated choice; a number (default the thesis' 10)
    is used as it is, with the cross-validation run beside it for the report unless
    ``cross_validate`` is False.
    """
    if n_states is not None and not 2 <= n_states <= 60:
        raise BoxesTrainError(f"n_states must be in 2..60, got {n_states}")
    tick = progress or (lambda _s: None)
    files = sorted(Path(source).glob("*.raw.mcap"))
    if not files:
        raise BoxesTrainError(f"{source}: no *.raw.mcap recordings (make them with pbdlab "
                                f"collect boxes)")
    t0 = time.perf_counter()
    motions = [read_motion(f) for f in files]
    read_s = time.perf_counter() - t0
    trained_on = [{"file": str(f), "sha256": file_sha256(f)} for f in files]
    fitted = fit_boxes(motions, trained_on, n_states=n_states, seed=seed,
                       cross_validate=cross_validate, progress=tick, where=str(source))
    fitted.report["read_s"] = read_s
    fitted.write(Path(out))
    tick(f"wrote {out}")
    return fitted.report


def fit_boxes(motions: list[Motion], trained_on: list[dict[str, str]], *,
              n_states: int | None = THESIS_STATES, seed: int = 0, cross_validate: bool = True,
              progress: Callable[[str], None] | None = None, where: str = "dataset"
              ) -> FittedModel:
    """One HMM per primitive and the proto-symbol space over the motions in memory."""
    tick = progress or (lambda _s: None)
    by_primitive: dict[str, list[Motion]] = {}
    for m in motions:
        by_primitive.setdefault(m.primitive, []).append(m)
    if len(by_primitive) < 2:
        raise BoxesTrainError(f"{where}: demonstrations of {len(by_primitive)} primitive(s) "
                                f"({', '.join(by_primitive)}); a proto-symbol space needs 2")
    tick(f"read {len(motions)} demonstrations of {', '.join(by_primitive)}")
    with threadpool_limits(1):
        t1 = time.perf_counter()
        states_report: dict[str, Any] | None = None
        cv_choice: int | None = None
        if n_states is None or cross_validate:
            cv_choice, states_report = _choose_states(by_primitive, seed)
            tick(f"5-fold cross-validation prefers {cv_choice} states")
        if n_states is None:
            assert cv_choice is not None
            n_states = cv_choice
        cv_s = time.perf_counter() - t1
        t2 = time.perf_counter()
        hmms = {name: fit_hmm([v for m in ms for v in m.versions], n_states, seed)
                for name, ms in by_primitive.items()}
        fit_s = time.perf_counter() - t2
    labels = {name: (BOX_TASKS[ms[0].setup].label if ms[0].setup in BOX_TASKS else name)
              for name, ms in by_primitive.items()}
    names = list(hmms)
    space = ProtoSymbolSpace(n_dims=min(3, len(names) - 1)).fit(
        [hmms[n] for n in names], [labels[n] for n in names])
    tick(f"fitted {len(hmms)} HMMs of {n_states} states in {fit_s:.2f} s; proto-symbol "
         f"space stress-1 {space.stress1_:.4f}")
    arrays: dict[str, np.ndarray] = {"points": space.points_}
    for n, h in hmms.items():
        arrays.update({f"{n}/{k}": v for k, v in h.to_arrays().items()})
    durations = {n: float(np.mean([len(m.versions[0]) for m in ms]) / RATE_HZ)
                 for n, ms in by_primitive.items()}
    report: dict[str, Any] = {
        "primitives": names, "labels": labels, "n_states": n_states,
        "states_cv_choice": cv_choice, "states_selection": states_report,
        "demonstrations": {n: [m.session_id for m in ms] for n, ms in by_primitive.items()},
        "sequences_per_primitive": {n: len(ms) * len(CUTOFFS_HZ)
                                    for n, ms in by_primitive.items()},
        "mean_duration_s": durations,
        "distances": space.distances_.tolist(), "points": space.points_.tolist(),
        "stress": float(space.stress_), "stress1": float(space.stress1_),
        "classical_stress1": float(space.classical_stress1_),
        "negative_eigen_fraction": float(space.negative_eigen_fraction_),
        "mds": "classical MDS, refined by SMACOF from the classical solution",
        "converged": {n: bool(h.converged_) for n, h in hmms.items()},
        "cv_s": cv_s, "fit_s": fit_s,
    }
    info = {"trained_on": trained_on,
            "parameters": {"n_states": n_states, "seed": seed, "rate_hz": RATE_HZ,
                           "cutoffs_hz": list(CUTOFFS_HZ), "angles": list(ANGLE_NAMES)},
            "primitives": names, "labels": labels,
            "metrics": {k: report[k] for k in ("n_states", "stress", "stress1", "fit_s")}}
    return FittedModel(BOXES_KIND, BOXES_VERSION, arrays, info, report)


def load_boxes_model(folder: Path) -> BoxesModel:
    """Load a mimesis model folder; the proto-symbol space is rebuilt from its HMMs and
    checked against the stored points."""
    art = read_artifact(Path(folder), kind=BOXES_KIND, version=BOXES_VERSION)
    names = list(art.manifest.get("primitives", []))
    labels = dict(art.manifest.get("labels", {}))
    try:
        hmms = {}
        for n in names:
            prefix = f"{n}/"
            hmms[n] = LeftToRightHMM.from_arrays(
                {k[len(prefix):]: v for k, v in art.arrays.items() if k.startswith(prefix)})
        space = ProtoSymbolSpace(n_dims=min(3, len(names) - 1)).fit(
            [hmms[n] for n in names], [labels.get(n, n) for n in names])
    except (KeyError, ValueError) as exc:
        raise ArtifactError(f"{Path(folder) / 'arrays.npz'}: {exc}") from None
    if not np.allclose(space.points_, art.arrays["points"], atol=1e-6):
        raise ArtifactError(f"{Path(folder)}: the proto-symbol space rebuilt from the HMMs "
                            f"differs from the stored one")
    rate = float(art.manifest.get("parameters", {}).get("rate_hz", RATE_HZ))
    return BoxesModel(Path(folder), art.manifest, hmms, labels, space, rate)
