"""Grasp plans → Rerun: object, 1-σ GMM ellipsoids, start → plan lines, notes, blueprint."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from dashboards.grasp import GMM, NOTES, OBJECT, PLAN, PROJECTION, START, write_grasp_rrd
from tests.test_view import rerun_cli, rrd_views  # noqa: F401  # rerun_cli is a fixture

N_PLANS, N_COMPONENTS = 40, 5


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def synthetic_run(seed: int = 0) -> dict[str, object]:
    """A box, a cylinder-ish mesh, K skewed position Gaussians and n start → plan pairs."""
    rng = np.random.default_rng(seed)
    a = rng.normal(scale=0.02, size=(N_COMPONENTS, 3, 3))
    ring = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    verts = np.r_[np.c_[0.03 * np.cos(ring), 0.03 * np.sin(ring), np.full(12, -0.05)],
                  np.c_[0.03 * np.cos(ring), 0.03 * np.sin(ring), np.full(12, 0.05)]]
    faces = np.array([[i, (i + 1) % 12, 12 + i] for i in range(12)]
                     + [[(i + 1) % 12, 12 + (i + 1) % 12, 12 + i] for i in range(12)])
    start = rng.uniform(-0.3, 0.3, size=(N_PLANS, 3))
    return {
        "object_mesh": (verts, faces),
        "object_boxes": [(np.zeros(3), np.array([0.1, 0.05, 0.02]), random_quats(rng, 1)[0])],
        "gmm_means": rng.normal(scale=0.1, size=(N_COMPONENTS, 3)),
        "gmm_covs": a @ a.transpose(0, 2, 1) + 1e-6 * np.eye(3),
        "start_positions": start, "start_quats": random_quats(rng, N_PLANS),
        "planned_positions": 0.3 * start, "planned_quats": random_quats(rng, N_PLANS),
        "success": rng.random(N_PLANS) < 0.8,
        "notes": ["model: K=5, synthetic", "planned 40 grasps"],
    }


@pytest.fixture
def rrd(tmp_path: Path) -> Path:
    path = tmp_path / "grasp.rrd"
    write_grasp_rrd(str(path), "synthetic grasp plans", **synthetic_run())
    return path


def test_grasp_rrd_verifies_and_embeds_one_3d_view_and_a_text_log(
    rrd: Path, rerun_cli: Callable[..., subprocess.CompletedProcess[str]]  # noqa: F811
) -> None:
    assert rrd.exists() and rrd.stat().st_size > 4096
    verify = rerun_cli("rrd", "verify", str(rrd))

    assert verify.returncode == 0, verify.stderr
    assert "1 file verified without error" in verify.stdout + verify.stderr
    reader = RrdReader(rrd)
    assert len(reader.blueprints()) == 1
    kinds = sorted((kind, origin) for kind, origin, _ in rrd_views(rrd).values())
    assert kinds == [("3D", "/scene"), ("TextLog", NOTES)]


def test_grasp_rrd_holds_every_layer_with_one_instance_per_pose_and_component(
    rrd: Path,
) -> None:
    rows: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith((":centers", ":origins", ":positions", ":strips", ":text",
                              ":vertex_positions")):
                rows[chunk.entity_path] = sum(len(v) for v in batch.column(name).to_pylist())
    assert rows[GMM] == N_COMPONENTS
    assert rows[START] == rows[f"{PLAN}/approach"] == rows[PROJECTION] == N_PLANS
    assert rows[f"{OBJECT}/boxes"] == 1 and rows[f"{OBJECT}/mesh"] == 24
    assert rows[NOTES] == 2


def test_ellipsoid_axes_are_the_covariance_eigenvectors_at_one_sigma(rrd: Path) -> None:
    run = synthetic_run()
    covs = np.asarray(run["gmm_covs"])
    found = {}
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path != GMM:
            continue
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith((":half_sizes", ":quaternions")):
                found[name.split(":")[1]] = np.array(batch.column(name).to_pylist()[0])
    half, xyzw = found["half_sizes"], found["quaternions"]
    w, x, y, z = xyzw[:, 3], xyzw[:, 0], xyzw[:, 1], xyzw[:, 2]
    r = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                  2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                  2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
                 axis=1).reshape(-1, 3, 3)
    rebuilt = r @ (half[:, :, None] ** 2 * r.transpose(0, 2, 1))
    np.testing.assert_allclose(rebuilt, covs, atol=1e-5 * covs.max())
