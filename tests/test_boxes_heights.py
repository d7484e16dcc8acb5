"""Mixtures of the low and high grasps on the two-arm robot (thesis §5.3.2, Tables 5.3–5.4):
mixed in the palms' positions, they keep the squeeze while they lift; the average of the
joint angles opened the palms and let the box go."""

from __future__ import annotations

import numpy as np
import pytest

from learning.arm_kinematics import grasp_estimate, palm_positions
from learning.generation import generate
from learning.mixing import mix
from services.controller.boxes import (
    GENERATE_SAMPLES,
    MIXING_COORDINATES,
    execute_motion,
    generate_motion,
)
from services.trainer.boxes import load_boxes_model
from tests.conftest import TrainedMimesis


def _gap_opening_m(angles: np.ndarray) -> float:
    """Palm gap at the end of a motion less the gap at its grasp (FK), m."""
    palms = palm_positions(angles)
    gap = palms[:, 0, 1] - palms[:, 1, 1]
    return float(gap[-1] - gap[grasp_estimate(angles)["frame"]])


@pytest.mark.parametrize("high", [0.4, 0.5, 0.6])
def test_mixed_in_the_palms_the_low_and_high_grasps_keep_the_palm_gap_while_lifting(
        trained_mimesis: TrainedMimesis, high: float) -> None:
    model = load_boxes_model(trained_mimesis.model)
    pair = [model.hmms["high"], model.hmms["low"]]
    alone = max(abs(_gap_opening_m(generate(h, n_samples=GENERATE_SAMPLES, random_state=0)))
                for h in pair)
    in_palms = generate(mix(pair, [high, 1 - high], coordinates=MIXING_COORDINATES),
                        n_samples=GENERATE_SAMPLES, random_state=0)
    in_joints = generate(mix(pair, [high, 1 - high]), n_samples=GENERATE_SAMPLES,
                         random_state=0)
    assert abs(_gap_opening_m(in_palms)) < max(alone, 0.005) + 0.002
    assert _gap_opening_m(in_joints) > 0.02  # what the joint angles' average does


def test_the_half_mixture_of_the_low_and_high_grasps_lifts_and_holds_a_box(
        trained_mimesis: TrainedMimesis) -> None:
    model = load_boxes_model(trained_mimesis.model)
    coefficients = dict.fromkeys(model.primitives, 0.0) | {"high": 0.5, "low": 0.5}
    g = generate_motion(model, coefficients)
    height = grasp_estimate(g.angles)["box_centre_height_m"]  # where the palms close, by FK
    cfg, run = execute_motion(g.angles, model.rate_hz, "height", height)
    assert cfg.box_centre_height_m == pytest.approx(height)
    assert run.success, run.failure
    assert run.lifted_m >= 0.05 and run.slip_m < 0.01
