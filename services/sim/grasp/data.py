"""Grasp training data by trial and error in simulation (thesis §3.2.1, "Simulation").

A lattice of hand positions surrounds the object: directions on a Fibonacci sphere, and along
each direction a few shells at given gaps between the palm face and the object surface (the
surface found by a ray towards the centre). Every palm normal points at the object centre and
the fingers' direction about it is fixed by the lattice (the thesis' Fig. 3-3, "the short
arrows represent the fixed finger directions"); each candidate gets a random finger spread,
then small random perturbations of position, tilt and roll so the candidates cover the space
continuously. (A uniformly random roll instead spreads each approach's grasps round a circle
of orientations that a Gaussian covers badly: on the cylinder, K = 40 planned 64 % force
closure from such data against 87 % from the lattice's.) Each is tried
with :meth:`GraspWorld.try_grasp`; candidates in collision are dropped and only force-closure
grasps (Ferrari–Canny ε > 0, :mod:`learning.grasp_quality`) are kept, as h (hand position in the
object frame, m), the hand quaternion (wxyz), θ (spread, 3 flexions, rad) and ε.

All random draws happen in the calling process from ``seed``, and every trial resets the world,
so the result is the same for a seed whatever ``jobs`` is. Files: ``arrays.npz`` (no pickle)
and ``manifest.json``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from learning.grasp_quality import epsilon_quality
from learning.rotations import quat_to_o6
from services.sim.grasp.world import GraspWorld, GraspWorldConfig, ObjectSpec
from services.sim.hand import hand_sha256

__all__ = [
    "GenerationParams",
    "GraspDataset",
    "candidates",
    "fibonacci_sphere",
    "generate",
    "read_dataset",
    "write_dataset",
]

PALM_FACE_M = 0.06  # palm frame origin to the palm face along the approach (URDF)
_SPREAD_RANGE_RAD = (-0.523599, 0.785398)  # fingerN_spread limits (URDF)
_CHUNK = 20  # trials per task sent to a worker

Progress = Callable[[int, int], None]  # (tried so far, total)


@dataclass(frozen=True)
class GenerationParams:
    """Lattice and acceptance settings (m, rad)."""

    gaps_m: tuple[float, ...] = (0.0, 0.03, 0.06, 0.09)  # palm face to surface
    position_noise_m: float = 0.005
    tilt_noise_rad: float = 0.05
    # The roll about the palm normal: fixed by the lattice (the thesis' "fixed finger
    # directions", Fig. 3-3) plus this noise; ``None`` draws it uniformly in [0, 2π).
    roll_noise_rad: float | None = 0.05
    mu: float = 0.5  # friction used for ε (conservative: the pads have 1.2)
    n_edges: int = 8


@dataclass
class GraspDataset:
    """Kept (force-closure, collision-free) grasps of one object, and the run's counts.

    Arrays: ``h_m`` (n, 3), ``quat_wxyz`` (n, 4), ``theta_rad`` (n, 4) = (spread, flex1..3),
    ``epsilon`` (n,), ``n_contacts`` (n,).
    """

    spec: ObjectSpec
    h_m: np.ndarray
    quat_wxyz: np.ndarray
    theta_rad: np.ndarray
    epsilon: np.ndarray
    n_contacts: np.ndarray
    n_tried: int
    n_collision: int
    elapsed_s: float
    seed: int
    params: GenerationParams = field(default_factory=GenerationParams)

    def features(self) -> np.ndarray:
        """The rows a grasp GMM learns from, (n_kept, 9 + n_theta): [h (m), o6, θ (rad)]."""
        return np.column_stack([self.h_m, quat_to_o6(self.quat_wxyz), self.theta_rad])

    @property
    def n_kept(self) -> int:
        return len(self.epsilon)

    @property
    def kept_per_s(self) -> float:
        """Feasible grasps per second of wall time."""
        return self.n_kept / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def tried_per_s(self) -> float:
        return self.n_tried / self.elapsed_s if self.elapsed_s > 0 else 0.0


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit directions (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z**2)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _palm_towards(directions: np.ndarray) -> Rotation:
    """Rotations whose z axis (the palm normal) is −direction, x axis arbitrary but fixed."""
    z = -directions
    helper = np.where(np.abs(z[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return Rotation.from_matrix(np.stack([x, y, z], axis=2))


def candidates(
    surface_m: Callable[[np.ndarray], np.ndarray],
    n_candidates: int,
    rng: np.random.Generator,
    params: GenerationParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hand positions (n, 3) m, quaternions wxyz (n, 4) and spreads (n,) rad of the lattice.

    ``surface_m`` maps unit directions (k, 3) to the centre–surface distance along each (m).
    """
    n_shells = len(params.gaps_m)
    n_dirs = -(-n_candidates // n_shells)
    dirs = fibonacci_sphere(n_dirs)
    surface = surface_m(dirs)
    surface = np.where(np.isfinite(surface), surface, np.nanmax(surface))
    gaps = np.asarray(params.gaps_m)
    # shells vary fastest, so any prefix of the list still surrounds the whole object
    d = np.repeat(dirs, n_shells, axis=0)[:n_candidates]
    dist = (np.repeat(surface, n_shells) + PALM_FACE_M + np.tile(gaps, n_dirs))[:n_candidates]
    pos = d * dist[:, None] + rng.normal(0.0, params.position_noise_m, (n_candidates, 3))
    roll_rad = (rng.uniform(0, 2 * np.pi, n_candidates) if params.roll_noise_rad is None
                else rng.normal(0.0, params.roll_noise_rad, n_candidates))
    roll = Rotation.from_rotvec(np.outer(roll_rad, [0, 0, 1]))
    tilt = Rotation.from_rotvec(rng.normal(0.0, params.tilt_noise_rad, (n_candidates, 3)))
    rot = tilt * _palm_towards(d) * roll
    quat = rot.as_quat()[:, [3, 0, 1, 2]]
    spread = rng.uniform(*_SPREAD_RANGE_RAD, n_candidates)
    return pos, quat, spread


# -- trials (in worker processes) -------------------------------------------------------------
_WORLD: GraspWorld | None = None


def _init_worker(spec: ObjectSpec, config: GraspWorldConfig) -> None:
    global _WORLD
    _WORLD = GraspWorld(config)
    _WORLD.set_object(spec)


def _trial_rows(world: GraspWorld, pos: np.ndarray, quat: np.ndarray, spread: np.ndarray,
                params: GenerationParams) -> np.ndarray:
    """Rows (k, 7): in_collision, θ (4), ε, number of contacts."""
    rows = np.zeros((len(pos), 7))
    for i in range(len(pos)):
        r = world.try_grasp(pos[i], quat[i], float(spread[i]))
        eps = 0.0
        if not r.in_collision and len(r.contact_points_m):
            eps = epsilon_quality(r.contact_points_m, r.contact_normals, mu=params.mu,
                                  n_edges=params.n_edges, rho_m=world.rho_m)
        rows[i] = [r.in_collision, *r.theta_rad, eps, len(r.contact_points_m)]
    return rows


def _worker_chunk(args: tuple[np.ndarray, np.ndarray, np.ndarray, GenerationParams]) -> np.ndarray:
    assert _WORLD is not None
    return _trial_rows(_WORLD, *args)


def _chunks(pos: np.ndarray, quat: np.ndarray, spread: np.ndarray,
            params: GenerationParams) -> Iterator[tuple[Any, ...]]:
    for s in range(0, len(pos), _CHUNK):
        yield pos[s:s + _CHUNK], quat[s:s + _CHUNK], spread[s:s + _CHUNK], params


def generate(
    spec: ObjectSpec,
    n_candidates: int,
    seed: int = 0,
    jobs: int = 2,
    progress: Progress | None = None,
    *,
    params: GenerationParams | None = None,
    config: GraspWorldConfig | None = None,
) -> GraspDataset:
    """Try ``n_candidates`` lattice grasps on ``spec`` over ``jobs`` processes; keep the
    force-closure ones. ``progress(tried, total)`` is called after each chunk."""
    params = params or GenerationParams()
    config = config or GraspWorldConfig()
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    with GraspWorld(config) as world:
        world.set_object(spec)
        pos, quat, spread = candidates(world.surface_distance_m, n_candidates, rng, params)
        if jobs <= 1:
            parts = []
            for args in _chunks(pos, quat, spread, params):
                parts.append(_trial_rows(world, *args))
                if progress:
                    progress(min(len(parts) * _CHUNK, n_candidates), n_candidates)
    if jobs > 1:
        parts = []
        with mp.get_context("spawn").Pool(jobs, _init_worker, (spec, config)) as pool:
            for rows in pool.imap(_worker_chunk, _chunks(pos, quat, spread, params)):
                parts.append(rows)
                if progress:
                    progress(min(len(parts) * _CHUNK, n_candidates), n_candidates)
    rows = np.vstack(parts) if parts else np.zeros((0, 7))
    collision = rows[:, 0] > 0
    keep = ~collision & (rows[:, 5] > 0)
    return GraspDataset(
        spec=spec, h_m=pos[keep], quat_wxyz=quat[keep], theta_rad=rows[keep, 1:5],
        epsilon=rows[keep, 5], n_contacts=rows[keep, 6].astype(int), n_tried=n_candidates,
        n_collision=int(collision.sum()), elapsed_s=time.perf_counter() - t0, seed=seed,
        params=params,
    )


# -- files ------------------------------------------------------------------------------------
_ARRAYS = ("h_m", "quat_wxyz", "theta_rad", "epsilon", "n_contacts")


def write_dataset(path_dir: Path, ds: GraspDataset) -> Path:
    """Write ``arrays.npz`` and ``manifest.json`` into ``path_dir`` (created); return it."""
    d = Path(path_dir)
    d.mkdir(parents=True, exist_ok=True)
    np.savez(d / "arrays.npz", **{k: getattr(ds, k) for k in _ARRAYS})
    manifest = {
        "kind": "grasp_dataset",
        "object": ds.spec.to_dict(),
        "object_name": ds.spec.name,
        "hand_urdf_sha256": hand_sha256(),
        "n_tried": ds.n_tried,
        "n_collision": ds.n_collision,
        "n_kept": ds.n_kept,
        "kept_rate": ds.n_kept / ds.n_tried if ds.n_tried else 0.0,
        "kept_per_s": ds.kept_per_s,
        "tried_per_s": ds.tried_per_s,
        "elapsed_s": ds.elapsed_s,
        "seed": ds.seed,
        "params": asdict(ds.params),
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    (d / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return d


def read_dataset(path_dir: Path) -> GraspDataset:
    """Read a dataset written by :func:`write_dataset`."""
    d = Path(path_dir)
    m = json.loads((d / "manifest.json").read_text())
    with np.load(d / "arrays.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in _ARRAYS}
    prm = m["params"]
    params = GenerationParams(**{**prm, "gaps_m": tuple(prm["gaps_m"])})
    return GraspDataset(spec=ObjectSpec.from_dict(m["object"]), n_tried=m["n_tried"],
                        n_collision=m["n_collision"], elapsed_s=m["elapsed_s"], seed=m["seed"],
                        params=params, **arrays)
