"""The arrays a raw recording is read into: one dataclass per sensor stream, and the whole
recording (:class:`RecordingArrays`).

Every stream is sorted by host receive time (MCAP ``log_time``, unix ns); device stamps are
kept as they are, each on its own clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Events", "Poses", "RecordingArrays", "Skeleton", "Tactile", "Wrench"]


@dataclass(frozen=True, eq=False)
class Wrench:
    """Force-torque samples, sorted by receive time.

    Attributes
    ----------
    receive_ns : (n,) int64, host receive time (MCAP ``log_time``), unix ns.
    stamp_ns : (n,) int64, device clock, ns.
    seq : (n,) uint64, per-stream sequence number.
    force_n : (n, 3) float64, force x/y/z in the sensor frame, N.
    torque_nm : (n, 3) float64, torque x/y/z in the sensor frame, N·m.
    """

    topic: str
    receive_ns: np.ndarray
    stamp_ns: np.ndarray
    seq: np.ndarray
    force_n: np.ndarray
    torque_nm: np.ndarray


@dataclass(frozen=True, eq=False)
class Poses:
    """Poses of one mocap body in its parent frame, sorted by receive time.

    Attributes
    ----------
    receive_ns : (n,) int64, host receive time, unix ns.
    stamp_ns : (n,) int64, device clock, ns.
    translation_m : (n, 3) float64, m.
    rotation_xyzw : (n, 4) float64, unit quaternion, x y z w.
    """

    topic: str
    parent_frame: str
    child_frame: str
    receive_ns: np.ndarray
    stamp_ns: np.ndarray
    translation_m: np.ndarray
    rotation_xyzw: np.ndarray


@dataclass(frozen=True, eq=False)
class Tactile:
    """Tactile frames, sorted by receive time.

    Attributes
    ----------
    patch_names : (p,) names from the channel metadata.
    patch_area_mm2 : (p,) float64 patch areas, mm², or None when the channel does not say.
    receive_ns, stamp_ns, seq : (n,) as in :class:`Wrench`.
    pressure_kpa : (n, p) float32, kPa.
    """

    topic: str
    patch_names: tuple[str, ...]
    patch_area_mm2: np.ndarray | None
    receive_ns: np.ndarray
    stamp_ns: np.ndarray
    seq: np.ndarray
    pressure_kpa: np.ndarray

    def total_force_n(self) -> np.ndarray | None:
        """(n,) Σ pressure × area over all patches, N (kPa·mm² = 1e-3 N); None without areas."""
        if self.patch_area_mm2 is None:
            return None
        return self.pressure_kpa.astype(np.float64) @ self.patch_area_mm2 * 1e-3


@dataclass(frozen=True, eq=False)
class Skeleton:
    """Skeleton frames in the depth camera's frame, sorted by receive time.

    Attributes
    ----------
    joint_names : (j,) names from the channel metadata.
    receive_ns, stamp_ns, seq : (n,) as in :class:`Wrench`.
    body_id : (n,) uint32.
    position_m : (n, j, 3) float64, camera frame (y up, z away from the camera), m.
    state : (n, j) int8, ``SkeletonFrame.TrackingState`` (0 not tracked, 1 inferred, 2 tracked).
    """

    topic: str
    joint_names: tuple[str, ...]
    receive_ns: np.ndarray
    stamp_ns: np.ndarray
    seq: np.ndarray
    body_id: np.ndarray
    position_m: np.ndarray
    state: np.ndarray


@dataclass(frozen=True, eq=False)
class Events:
    """Session events, sorted by receive time: (n,) receive_ns, kind names and one-line texts."""

    topic: str
    receive_ns: np.ndarray
    kind: tuple[str, ...]
    text: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class RecordingArrays:
    """One rig's streams of a raw recording, decoded into arrays.

    Attributes
    ----------
    start_ns : host receive time of the file's first message, unix ns: zero of the timeline.
    poses : mocap bodies by name (``cap``, ``hand``).
    metadata : MCAP metadata records by name (``session``, ``device/ft``, ...).
    messages : decoded messages per topic that the view shows.
    skipped : messages per topic that it leaves out (quarantine, other rigs, streams it does
        not show, payloads that do not decode).
    truncated : the file ended before its footer; what was readable was kept.
    """

    path: Path
    rig: str
    start_ns: int
    wrench: Wrench | None
    poses: dict[str, Poses]
    tactile: Tactile | None
    skeleton: Skeleton | None
    events: Events | None
    metadata: dict[str, dict[str, str]]
    messages: dict[str, int]
    skipped: dict[str, int]
    truncated: bool

    @property
    def duration_s(self) -> float:
        """Receive time from the first to the last shown message, s."""
        ends = [int(a.receive_ns[-1]) for a in self._streams() if len(a.receive_ns)]
        return (max(ends) - self.start_ns) / 1e9 if ends else 0.0

    def _streams(self) -> list[Wrench | Poses | Tactile | Skeleton | Events]:
        found = [self.wrench, self.tactile, self.skeleton, self.events, *self.poses.values()]
        return [s for s in found if s is not None]

