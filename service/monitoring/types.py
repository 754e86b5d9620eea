"""Values the monitors take and return: observations, robot trajectories, metrics.

The monitors read a calibration through the structural protocols below (satisfied by
``service.calibration.model.CameraCalibration`` and ``TagReference``), so this package does not
depend on its sibling ``service.calibration``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import validate_T
from service.geometry.se3 import ORTHONORMAL_TOL
from service.vision.apriltag import TagDetection
from service.vision.camera import CameraModel

Array = NDArray[np.float64]

#: Metric kinds of API.md, with their units.
UNITS: dict[str, str] = {
    "fixed_tag_drift_mm": "mm",
    "camera_shift_mm": "mm",
    "camera_rotation_deg": "deg",
    "wrist_discrepancy_mm": "mm",
    "wrist_discrepancy_window_mm": "mm",
    "temporal_offset_ms": "ms",
    "ee_projection_px": "px",
    "temporal_skew_ms": "ms",
}


class CameraCalibrationLike(Protocol):
    """What a monitor reads of one camera's pinned calibration."""

    @property
    def camera_id(self) -> str: ...
    @property
    def intrinsics(self) -> CameraModel: ...
    @property
    def parent(self) -> str: ...
    @property
    def T_parent_camera(self) -> Array: ...


class TagReferenceLike(Protocol):
    """A tag's reference pose in the base frame (``camera_id`` None: the rig-wide one)."""

    @property
    def tag_id(self) -> int: ...
    @property
    def camera_id(self) -> str | None: ...
    @property
    def T_base_tag(self) -> Array: ...


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameTags:
    """The tags one camera saw in one frame; ``timestamp_s`` in the robot's time base."""

    camera_id: str
    timestamp_s: float
    detections: tuple[TagDetection, ...] = ()

    def __post_init__(self) -> None:
        if not np.isfinite(self.timestamp_s):
            raise ValueError(f"timestamp of a {self.camera_id} frame must be finite")
        object.__setattr__(self, "detections", tuple(self.detections))


@dataclass(frozen=True, slots=True, kw_only=True)
class RobotTrajectory:
    """FK poses of the end effector: ``times_s`` (N,) strictly increasing, ``T_base_ee`` (N, 4, 4)."""

    times_s: Array = field(repr=False)
    T_base_ee: Array = field(repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=np.float64).reshape(-1)
        T = np.asarray(self.T_base_ee, dtype=np.float64).reshape(-1, 4, 4)
        if t.shape[0] != T.shape[0]:
            raise ValueError("times_s and T_base_ee must have the same length")
        if not np.all(np.isfinite(t)) or (t.size > 1 and not np.all(np.diff(t) > 0)):
            raise ValueError("robot state times must be finite and strictly increasing")
        if T.shape[0]:
            R = T[:, :3, :3]
            ortho = np.max(np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)), axis=(1, 2))
            bad = ~np.all(np.isfinite(T), axis=(1, 2))
            bad |= np.any(T[:, 3] != [0.0, 0.0, 0.0, 1.0], axis=1)
            bad |= ~(ortho <= ORTHONORMAL_TOL) | (np.linalg.det(R) < 0)
            if np.any(bad):
                i = int(np.argmax(bad))
                validate_T(T[i])  # raises GeometryError saying what is wrong with it
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "T_base_ee", T)

    @classmethod
    def from_states(cls, times_s: ArrayLike, T_base_ee: ArrayLike) -> RobotTrajectory:
        """Sorted by time, with duplicate timestamps dropped (the first kept)."""
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        T = np.asarray(T_base_ee, dtype=np.float64).reshape(-1, 4, 4)
        order = np.argsort(t, kind="stable")
        t, T = t[order], T[order]
        keep = np.concatenate([[True], np.diff(t) > 0]) if t.size else np.zeros(0, bool)
        return cls(times_s=t[keep], T_base_ee=T[keep])

    def covers(self, query_s: ArrayLike) -> NDArray[np.bool_]:
        q = np.asarray(query_s, dtype=np.float64)
        if self.times_s.size == 0:
            return np.zeros(q.shape, dtype=bool)
        inside: NDArray[np.bool_] = (q >= self.times_s[0]) & (q <= self.times_s[-1])
        return inside


@dataclass(frozen=True, slots=True, kw_only=True)
class Metric:
    """One monitored figure of one episode (API.md's metric object, before serialisation).

    ``value`` None means "not measurable" and ``detail["reason"]`` says why.
    """

    camera_id: str | None
    kind: str
    value: float | None
    unit: str
    threshold: float | None
    flagged: bool
    n_samples: int
    detail: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in UNITS:
            raise ValueError(f"unknown metric kind {self.kind!r}; known: {sorted(UNITS)}")
        if self.value is not None and not np.isfinite(self.value):
            raise ValueError(f"{self.kind} value must be finite or None")


@dataclass(frozen=True, slots=True, kw_only=True)
class EstablishedReference:
    """A tag reference measured from an episode (the storage layer keeps it as a TagReference)."""

    tag_id: int
    camera_id: str | None
    T_base_tag: Array = field(repr=False)
    n_frames: int


def exceeds(value: float | None, threshold: float | None) -> bool:
    """The flag rule: a measured value whose magnitude is over its threshold."""
    return value is not None and threshold is not None and abs(value) > threshold


def make_metric(
    kind: str,
    camera_id: str | None,
    value: float | None,
    threshold: float | None,
    n_samples: int,
    detail: Mapping[str, Any] | None = None,
) -> Metric:
    """A Metric with its unit and flag filled in."""
    if kind not in UNITS:
        raise ValueError(f"unknown metric kind {kind!r}; known: {sorted(UNITS)}")
    return Metric(
        camera_id=camera_id,
        kind=kind,
        value=None if value is None else float(value),
        unit=UNITS[kind],
        threshold=threshold,
        flagged=exceeds(value, threshold),
        n_samples=int(n_samples),
        detail=dict(detail or {}),
    )


def frames_of(frames: Sequence[FrameTags], camera_id: str) -> list[FrameTags]:
    """The frames of one camera, in time order."""
    return sorted((f for f in frames if f.camera_id == camera_id), key=lambda f: f.timestamp_s)
