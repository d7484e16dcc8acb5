"""From a recorded Kinect skeleton stream to training motions (thesis §5.3).

The pipeline the thesis describes for its bimanual box grasps: skeleton joints → 8 arm angles
(:mod:`learning.arm_angles`) → second-order low-pass filters at 1, 5 and 10 Hz, all three of
which are training data for the Mimesis Model. Here, in three pure steps:

1. :func:`skeleton_to_angles` drops joints the tracker did not mark TRACKED and joints that
   jump implausibly (:func:`outlier_mask`), interpolates each joint over the holes, resamples
   onto a uniform grid of the device clock and converts to angles;
2. :func:`lowpass` filters zero-phase;
3. :func:`training_motions` filters at each cutoff and trims all versions to the same span,
   from just before the arms leave the Ψ start pose to just after they come to rest.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from scipy.signal import butter, sosfiltfilt

from learning.arm_angles import ANGLE_NAMES, angles_from_skeleton
from learning.errors import ParameterError

__all__ = [
    "ANGLE_JOINTS",
    "TRACKED",
    "KinectMotionError",
    "lowpass",
    "motion_span",
    "outlier_mask",
    "skeleton_to_angles",
    "training_motions",
]

TRACKED = 2
"""``SkeletonFrame.TrackingState`` of a tracked joint (0 not tracked, 1 inferred)."""

ANGLE_JOINTS: tuple[str, ...] = (
    "shoulder_left", "shoulder_right", "elbow_left", "elbow_right",
    "wrist_left", "wrist_right", "neck", "torso",
)
"""The joints the arm angles are computed from."""

# Bones whose length a rigid body keeps; a large change means one end jumped.
_BONES: tuple[tuple[str, str], ...] = (
    ("shoulder_left", "elbow_left"), ("elbow_left", "wrist_left"),
    ("shoulder_right", "elbow_right"), ("elbow_right", "wrist_right"),
    ("shoulder_left", "shoulder_right"), ("neck", "torso"),
)


_MIN_SAMPLES = 10


class KinectMotionError(ParameterError):
    """A skeleton stream or angle series that cannot be turned into training motions."""


def _running_median(x: np.ndarray, window: int) -> np.ndarray:
    """Median over ``window`` samples centred on each one, along axis 0, ignoring NaN.

    The ends are padded by odd reflection (2·x[0] - x[k]), so a joint moving steadily at the
    start or end of the stream is its own median there too.
    """
    half = window // 2
    if len(x) > half:
        head = 2.0 * x[:1] - x[half:0:-1]
        tail = 2.0 * x[-1:] - x[-2 : -half - 2 : -1]
    else:
        head = tail = np.full((half, *x.shape[1:]), np.nan)
    padded = np.concatenate([head, x, tail])
    views = np.lib.stride_tricks.sliding_window_view(padded, window, axis=0)
    with warnings.catch_warnings():  # all-NaN windows (a joint lost for a while) stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(views, axis=-1)


def outlier_mask(position_m: np.ndarray, valid: np.ndarray, joint_names: Sequence[str], *,
                 window: int = 7, jump_m: float = 0.03,
                 bone_tolerance_m: float = 0.04) -> np.ndarray:
    """Joints (n, J) that jumped implausibly, as a bool mask (True: reject).

    Two tests on the ``valid`` (n, J) joints of ``position_m`` (n, J, 3), m:

    - median filter: a joint farther than ``jump_m`` from the median of its own positions over
      ``window`` consecutive samples (about 0.23 s at 30 Hz: short enough that a moving arm's
      median follows it within a few mm, long enough that one glitch does not move it);
    - bone length: where a bone of ``_BONES`` is more than ``bone_tolerance_m`` longer or
      shorter than its median length over the stream, its end farther from its running median
      is rejected.

    With the simulated Kinect (σ 8 mm per axis, glitches of 3–8 cm) the defaults reject about
    0.5 % of good joints and most glitches; those left are the smallest, near 3 cm.
    """
    pos = np.where(valid[..., None], position_m, np.nan)
    residual = np.linalg.norm(pos - _running_median(pos, window), axis=2)
    reject = residual > jump_m
    names = list(joint_names)
    for a, b in _BONES:
        if a not in names or b not in names:
            continue
        ia, ib = names.index(a), names.index(b)
        length = np.linalg.norm(pos[:, ia] - pos[:, ib], axis=1)
        ok = np.isfinite(length) & ~reject[:, ia] & ~reject[:, ib]
        if ok.sum() < 3:
            continue
        off = np.abs(length - np.median(length[ok])) > bone_tolerance_m
        a_worse = residual[:, ia] >= residual[:, ib]
        reject[:, ia] |= off & a_worse
        reject[:, ib] |= off & ~a_worse
    return reject & valid


def _check_stream(stamp_ns: np.ndarray, position_m: np.ndarray, state: np.ndarray,
                  joint_names: Sequence[str]) -> None:
    n = len(stamp_ns)
    if stamp_ns.ndim != 1 or n < 2:
        raise KinectMotionError(f"expected stamps of shape (n,) with n ≥ 2, found {stamp_ns.shape}")
    j = len(joint_names)
    if position_m.shape != (n, j, 3) or state.shape != (n, j):
        raise KinectMotionError(
            f"expected positions ({n}, {j}, 3) and states ({n}, {j}) for {n} stamps and {j} "
            f"joint names, found {position_m.shape} and {state.shape}")
    steps = np.diff(stamp_ns)
    if (steps <= 0).any():
        k = int(np.argmax(steps <= 0))
        raise KinectMotionError(f"expected strictly increasing stamps, found a step of "
                                f"{int(steps[k])} ns after sample {k}")
    missing = [name for name in ANGLE_JOINTS if name not in joint_names]
    if missing:
        raise KinectMotionError(f"expected joints {list(ANGLE_JOINTS)}, found {list(joint_names)} "
                                f"(missing {missing})")


def _check_gaps(name: str, t_s: np.ndarray, ok: np.ndarray, max_gap_s: float) -> None:
    """Raise naming ``name`` and the time where it is missing for more than ``max_gap_s``."""
    if not ok.any():
        raise KinectMotionError(f"expected joint {name} tracked somewhere, found it never is")
    edges = np.concatenate([[t_s[0]], t_s[ok], [t_s[-1]]])
    gaps = np.diff(edges)
    k = int(np.argmax(gaps))
    if gaps[k] > max_gap_s:
        raise KinectMotionError(
            f"expected joint {name} missing for at most {max_gap_s:g} s, found a gap of "
            f"{gaps[k]:.3f} s from t = {edges[k]:.3f} s to {edges[k + 1]:.3f} s")


def skeleton_to_angles(stamp_ns: np.ndarray, position_m: np.ndarray, state: np.ndarray,
                       joint_names: Sequence[str], *, rate_hz: float = 30.0,
                       max_gap_s: float = 0.5, jump_m: float = 0.03,
                       bone_tolerance_m: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Arm angles on a uniform grid from a recorded skeleton stream.

    Parameters
    ----------
    stamp_ns : ndarray, shape (n,)
        Device-clock stamps, ns, strictly increasing (any offset: time starts at the first).
    position_m : ndarray, shape (n, J, 3)
        Joint positions in the camera frame, m (any fixed frame will do).
    state : ndarray, shape (n, J)
        Tracking states; anything but ``TRACKED`` counts as missing.
    joint_names : sequence of str, length J
        Must include ``ANGLE_JOINTS``.
    rate_hz : float
        Rate of the output grid, Hz.
    max_gap_s : float
        Longest stretch, s, a joint may be missing (including at the ends) and be interpolated.
    jump_m, bone_tolerance_m : float
        Outlier thresholds, m (see :func:`outlier_mask`).

    Returns
    -------
    t_s : ndarray, shape (m,)
        Grid times, s of the device clock since the first stamp: ``k / rate_hz``.
    angles : ndarray, shape (m, 8)
        Arm angles, rad, ordered as ``ANGLE_NAMES``.

    Raises
    ------
    KinectMotionError
        On malformed input, or a joint missing longer than ``max_gap_s`` (naming it and when).
    """
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    position_m = np.asarray(position_m, dtype=float)
    state = np.asarray(state)
    _check_stream(stamp_ns, position_m, state, joint_names)
    if not rate_hz > 0.0:
        raise KinectMotionError(f"expected rate_hz > 0, found {rate_hz!r}")
    t_s = (stamp_ns - stamp_ns[0]).astype(float) * 1e-9
    valid = (state == TRACKED) & np.isfinite(position_m).all(axis=2)
    valid &= ~outlier_mask(position_m, valid, joint_names, jump_m=jump_m,
                           bone_tolerance_m=bone_tolerance_m)
    grid = np.arange(int(np.floor(t_s[-1] * rate_hz + 1e-9)) + 1) / rate_hz
    resampled = np.empty((len(grid), len(ANGLE_JOINTS), 3))
    names = list(joint_names)
    for k, name in enumerate(ANGLE_JOINTS):
        j = names.index(name)
        ok = valid[:, j]
        _check_gaps(name, t_s, ok, max_gap_s)
        for axis in range(3):
            resampled[:, k, axis] = np.interp(grid, t_s[ok], position_m[ok, j, axis])
    return grid, angles_from_skeleton(resampled, ANGLE_JOINTS)


def lowpass(angles: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    """Second-order Butterworth low-pass of ``angles`` (m, ...) along axis 0, applied zero-phase.

    The thesis filters each demonstration with second-order low-pass filters. Run forwards and
    backwards (``sosfiltfilt``), the filter delays nothing, so key poses stay where they were
    demonstrated and the 1, 5 and 10 Hz versions line up sample by sample; this is possible
    because the whole recording is at hand (offline). The price: the magnitude response is
    squared, so the result rolls off like a fourth-order filter and is -6 dB (not -3 dB) at
    ``cutoff_hz``.

    Parameters
    ----------
    angles : ndarray, shape (m, ...)
        Uniformly sampled signal (e.g. angles in rad), m ≥ 10, at rest at both ends (the
        padding mirrors the ends).
    rate_hz : float
        Sampling rate, Hz.
    cutoff_hz : float
        Cutoff of the second-order design, Hz, below ``rate_hz / 2``.
    """
    x = np.asarray(angles, dtype=float)
    if not 0.0 < cutoff_hz < 0.5 * rate_hz:
        raise KinectMotionError(f"expected a cutoff between 0 and {0.5 * rate_hz:g} Hz "
                                f"(half of {rate_hz:g} Hz), found {cutoff_hz!r} Hz")
    sos = butter(2, cutoff_hz, btype="low", fs=rate_hz, output="sos")
    if len(x) < _MIN_SAMPLES:
        raise KinectMotionError(f"expected at least {_MIN_SAMPLES} samples to filter, "
                                f"found {len(x)}")
    # Mirror padding over about three time constants: a recording starts and ends at rest, and
    # the default (odd) padding would pin the output to the noisy first and last samples.
    pad = min(len(x) - 1, int(np.ceil(3.0 * rate_hz / cutoff_hz)))
    return sosfiltfilt(sos, x, axis=0, padtype="even", padlen=pad)


def _rate_of(t_s: np.ndarray) -> float:
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or len(t) < 2:
        raise KinectMotionError(f"expected grid times of shape (m,) with m ≥ 2, found {t.shape}")
    step = np.diff(t)
    dt = float(np.median(step))
    if dt <= 0.0 or np.max(np.abs(step - dt)) > 1e-6 * dt + 1e-9:
        raise KinectMotionError(f"expected a uniform time grid, found steps from {step.min():g} "
                                f"to {step.max():g} s")
    return 1.0 / dt


def motion_span(t_s: np.ndarray, smooth_angles: np.ndarray, *,
                speed_threshold_rad_s: float = 0.5, margin_s: float = 0.25) -> tuple[int, int]:
    """Slice bounds ``(start, stop)`` of the movement in uniformly sampled ``smooth_angles``.

    The angular speed is the Euclidean norm over the 8 angles of their time derivative, rad/s.
    The movement runs from the first to the last sample where it exceeds
    ``speed_threshold_rad_s``, widened by ``margin_s`` on each side; pauses within it (the hands
    settling on the box) stay inside. The default, 0.5 rad/s (about 29 °/s), sits between what
    Kinect noise leaves in a held pose after a 1 Hz filter (peaks of 0.25–0.55 rad/s with the
    simulated Kinect's 8 mm) and the slowest stage of a grasp (the high box's lift, peaking near
    0.85 rad/s; reaches peak at 4–5.5 rad/s). A noise bump above it only widens the span into
    the hold; a higher threshold would start cutting off the lift.
    """
    rate = _rate_of(t_s)
    q = np.asarray(smooth_angles, dtype=float)
    speed = np.linalg.norm(np.gradient(q, 1.0 / rate, axis=0), axis=1)
    moving = np.flatnonzero(speed > speed_threshold_rad_s)
    if len(moving) == 0:
        raise KinectMotionError(f"expected a movement faster than {speed_threshold_rad_s:g} rad/s, "
                                f"found at most {float(np.max(speed)):.3f} rad/s")
    margin = int(round(margin_s * rate))
    return max(int(moving[0]) - margin, 0), min(int(moving[-1]) + margin + 1, len(q))


def training_motions(t_s: np.ndarray, angles: np.ndarray,
                     cutoffs_hz: Sequence[float] = (1.0, 5.0, 10.0), *,
                     speed_threshold_rad_s: float = 0.5,
                     margin_s: float = 0.25) -> list[np.ndarray]:
    """The filtered versions of one demonstration used as training data (thesis §5.3).

    Parameters
    ----------
    t_s : ndarray, shape (m,)
        Uniform grid times, s (as from :func:`skeleton_to_angles`).
    angles : ndarray, shape (m, 8)
        Arm angles, rad.
    cutoffs_hz : sequence of float
        One :func:`lowpass` cutoff per output, Hz.
    speed_threshold_rad_s, margin_s : float
        Trim (see :func:`motion_span`), found on the version filtered at the lowest cutoff
        and applied to all, so the outputs have equal length and line up sample by sample.

    Returns
    -------
    list of ndarray, each of shape (k, 8)
        Filtered and trimmed angles, rad, in the order of ``cutoffs_hz``; sample i is at
        ``t_s[start + i]``.
    """
    q = np.asarray(angles, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(ANGLE_NAMES) or len(q) != len(t_s):
        raise KinectMotionError(f"expected angles ({len(t_s)}, {len(ANGLE_NAMES)}), "
                                f"found {q.shape}")
    if not cutoffs_hz:
        raise KinectMotionError("expected at least one cutoff, found none")
    rate = _rate_of(t_s)
    filtered = [lowpass(q, rate, float(c)) for c in cutoffs_hz]
    slowest = filtered[int(np.argmin(cutoffs_hz))]
    start, stop = motion_span(t_s, slowest, speed_threshold_rad_s=speed_threshold_rad_s,
                              margin_s=margin_s)
    return [f[start:stop] for f in filtered]
