"""Values the monitors take and return: observations, robot trajectories, metrics.

The monitors read a calibration through the structural protocols below (satisfied by
``service.calibration.model.CameraCalibration`` and ``TagReference``), so this package does not
depend on its sibling ``service.calibration``.
"""

from __future__ import annotations

import itertools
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


#: Robot states further apart than this (robot time), or than ``GAP_SPACINGS`` times their
#: median spacing if that is longer, leave a gap: missing data, not motion.
MAX_STATE_GAP_S = 1.0
GAP_SPACINGS = 10.0


@dataclass(frozen=True, slots=True, kw_only=True)
class ClockStep:
    """The robot's timestamps jumped between two states received one after the other:
    ``at_s`` the timestamp before the jump, ``step_s`` the jump (negative: back; positive: a
    jump forward, or states missing, longer than the trajectory's ``max_gap_s``)."""

    at_s: float
    step_s: float


def _doubly_covered(spans: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """The intervals (lo, hi), lo < hi, that two or more of the closed ``spans`` cover."""
    events = sorted(
        [(a, 1) for a, _ in spans] + [(b, -1) for _, b in spans], key=lambda e: (e[0], -e[1])
    )
    out: list[tuple[float, float]] = []
    depth, start = 0, 0.0
    for x, d in events:
        depth += d
        if d > 0 and depth == 2:
            start = x
        elif d < 0 and depth == 1 and x > start:
            if out and out[-1][1] >= start:
                out[-1] = (out[-1][0], x)
            else:
                out.append((start, x))
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class RobotTrajectory:
    """FK poses of the end effector: ``times_s`` (N,) strictly increasing, ``T_base_ee`` (N, 4, 4).

    ``gaps_s``: open intervals ``(t_k, t_k+1)`` between consecutive states where the robot's
    motion is unknown (states missing, or dropped because the robot's clock covered that time
    twice); :meth:`covers` is False inside them, so no monitor interpolates across one.
    ``clock_steps``: the robot clock's jumps that :meth:`from_arrivals` found.
    """

    times_s: Array = field(repr=False)
    T_base_ee: Array = field(repr=False)
    gaps_s: tuple[tuple[float, float], ...] = ()
    clock_steps: tuple[ClockStep, ...] = ()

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

    @classmethod
    def from_arrivals(
        cls, times_s: ArrayLike, T_base_ee: ArrayLike, *, max_gap_s: float | None = None
    ) -> RobotTrajectory:
        """From states in the order they were received (``times_s`` (N,), ``T_base_ee``
        (N, 4, 4)), finding where the robot's clock jumped.

        A timestamp lower than the one received before it is a step back (or states received
        out of order); a rise of more than ``max_gap_s`` a step forward (or states missing).
        Split there, the states form runs; a time two runs cover (the robot's clock went back
        and covered it again) cannot be told apart, so the states in it are dropped. The result
        is sorted by time (duplicates dropped, the first kept), with a gap wherever states are
        more than ``max_gap_s`` apart or a doubly covered stretch was dropped. ``max_gap_s``
        None: ``MAX_STATE_GAP_S``, or ``GAP_SPACINGS`` median spacings of the states if longer
        (a robot that sends a state every 2 s has no gap between two of them).
        """
        if max_gap_s is not None and not max_gap_s > 0:
            raise ValueError("max_gap_s must be positive")
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        T = np.asarray(T_base_ee, dtype=np.float64).reshape(-1, 4, 4)
        if t.shape[0] != T.shape[0]:
            raise ValueError("times_s and T_base_ee must have the same length")
        if not np.all(np.isfinite(t)):
            raise ValueError("robot state times must be finite")
        d = np.diff(t)
        if max_gap_s is None:
            rises = d[d > 0]
            spacing = float(np.median(rises)) if rises.size else 0.0
            max_gap_s = max(MAX_STATE_GAP_S, GAP_SPACINGS * spacing)
        cut = np.flatnonzero((d < 0) | (d > max_gap_s))  # a jump after state i
        steps = tuple(ClockStep(at_s=float(t[i]), step_s=float(d[i])) for i in cut)
        bounds = np.concatenate([[0], cut + 1, [t.size]]).astype(int)
        spans = [
            (float(np.min(t[a:b])), float(np.max(t[a:b])))
            for a, b in itertools.pairwise(bounds.tolist())
            if b > a
        ]
        twice = _doubly_covered(spans)
        keep = np.ones(t.size, dtype=bool)
        for lo, hi in twice:
            keep &= (t < lo) | (t > hi)
        base = cls.from_states(t[keep], T[keep])
        kt = base.times_s
        gaps: list[tuple[float, float]] = []
        if kt.size >= 2:
            wide = np.diff(kt) > max_gap_s
            for lo, _ in twice:
                k = int(np.searchsorted(kt, lo)) - 1  # the kept state before the dropped stretch
                if 0 <= k < kt.size - 1:
                    wide[k] = True
            gaps = [(float(kt[k]), float(kt[k + 1])) for k in np.flatnonzero(wide)]
        return cls(times_s=kt, T_base_ee=base.T_base_ee, gaps_s=tuple(gaps), clock_steps=steps)

    def covers(self, query_s: ArrayLike) -> NDArray[np.bool_]:
        """True where the states cover ``query_s`` (any shape): within their span, in no gap."""
        q = np.asarray(query_s, dtype=np.float64)
        if self.times_s.size == 0:
            return np.zeros(q.shape, dtype=bool)
        inside: NDArray[np.bool_] = (q >= self.times_s[0]) & (q <= self.times_s[-1])
        for lo, hi in self.gaps_s:
            inside &= (q <= lo) | (q >= hi)
        return inside

    def covers_span(self, lo_s: ArrayLike, hi_s: ArrayLike) -> NDArray[np.bool_]:
        """True where the whole interval ``[lo_s, hi_s]`` (same shapes) is covered."""
        lo = np.asarray(lo_s, dtype=np.float64)
        hi = np.asarray(hi_s, dtype=np.float64)
        out: NDArray[np.bool_] = self.covers(lo) & self.covers(hi)
        for a, b in self.gaps_s:
            out &= (hi <= a) | (lo >= b)
        return out

    def clock_detail(self) -> dict[str, Any]:
        """What a metric that used these states says of the clock's jumps (empty when none):
        ``clock_steps: [{at, step_s}]`` and the gaps it did not interpolate across,
        ``robot_state_gaps_s: [[lo, hi]]``."""
        if not self.clock_steps:
            return {}
        return {
            "clock_steps": [
                {"at": round(c.at_s, 6), "step_s": round(c.step_s, 6)} for c in self.clock_steps
            ],
            "robot_state_gaps_s": [[round(a, 6), round(b, 6)] for a, b in self.gaps_s],
        }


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
