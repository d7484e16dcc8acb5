"""The three-finger hand, shared by the bottle robot and the grasp world: its URDF and sizes.

The hand is ``urdf/three_finger_hand.urdf`` (root link ``palm``; its kinematics are in the
file's header comment). This module imports no pybullet (which prints on import), so a model
file's hand check (:func:`hand_sha256`) costs nothing; driving the hand in a pybullet world is
:mod:`services.sim.hand_control`. Lengths in m, angles in rad.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = [
    "DISTAL_RATIO",
    "FINGERS",
    "HAND_JOINTS",
    "OPEN_FLEX_RAD",
    "PAD_FRICTION",
    "PAD_RADIUS_M",
    "hand_sha256",
    "hand_urdf_path",
]

FINGERS = (1, 2, 3)
DISTAL_RATIO = 1.0 / 3.0  # Barrett outer-link coupling, q_distal = q_flex / 3
PAD_RADIUS_M = 0.008
OPEN_FLEX_RAD = -0.30  # fingers splayed: pads clear a 110 mm cap by about 3 cm
# Lateral friction of the fingertip pads (rubber on a plastic cap, μ ≈ 1–1.5); Bullet
# multiplies the two bodies' coefficients, so the cap is given 1.0 and μ = PAD_FRICTION.
PAD_FRICTION = 1.2
HAND_JOINTS: tuple[str, ...] = (
    "finger1_spread", "finger1_flex", "finger1_distal", "finger1_tip",
    "finger2_spread", "finger2_flex", "finger2_distal", "finger2_tip",
    "finger3_mount", "finger3_flex", "finger3_distal", "finger3_tip",
)

_URDF = Path(__file__).resolve().parent / "urdf" / "three_finger_hand.urdf"


def hand_urdf_path() -> Path:
    """Path of the three-finger hand's URDF (root link ``palm`` on the flange face)."""
    return _URDF


def hand_sha256() -> str:
    """sha256 of the hand URDF: what grasp datasets and models record, so a model made for
    another hand is refused."""
    return hashlib.sha256(hand_urdf_path().read_bytes()).hexdigest()
