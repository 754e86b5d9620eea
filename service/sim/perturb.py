"""Faults injected into a simulated rig, each a function of time so drift can start mid-session.

Every perturbation has a start ``start_s`` and a ramp ``duration_s`` (0: a step) on the robot's
clock; ``progress(t_s)`` is 0 before the start, rises linearly over the ramp and stays 1 after.
Pose changes are right-multiplied in the frame they move: a camera's mount becomes
``T_parent_camera @ delta``, a tag's pose ``T_base_tag @ delta``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import make_T, rvec_to_R

Array = NDArray[np.float64]


def _vec3(v: ArrayLike, name: str) -> Array:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers")
    return a


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class _Timed:
    start_s: float
    duration_s: float = 0.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.start_s) or not (self.duration_s >= 0):
            raise ValueError("start_s must be finite and duration_s >= 0")

    def progress(self, t_s: float) -> float:
        """0 before ``start_s``, linear over ``duration_s``, 1 afterwards."""
        if t_s < self.start_s:
            return 0.0
        if self.duration_s <= 0.0:
            return 1.0
        return float(min(1.0, (t_s - self.start_s) / self.duration_s))


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class MountShift(_Timed):
    """A camera's mount moves by ``translation_m`` and rotation vector ``rotation_rad`` (in the
    camera's own frame). A step (duration 0) is a fixed camera bumped; a ramp is a wrist mount
    slipping."""

    camera_id: str
    translation_m: Array = field(default_factory=lambda: np.zeros(3))
    rotation_rad: Array = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        super(MountShift, self).__post_init__()
        object.__setattr__(self, "translation_m", _vec3(self.translation_m, "translation_m"))
        object.__setattr__(self, "rotation_rad", _vec3(self.rotation_rad, "rotation_rad"))

    def delta(self, t_s: float) -> Array:
        """(4, 4) T_camera_camera' at ``t_s``."""
        p = self.progress(t_s)
        return make_T(rvec_to_R(p * self.rotation_rad), p * self.translation_m)


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class ClockOffset(_Timed):
    """The camera's clock runs ``offset_s`` behind the robot's: a frame exposed at robot time t
    is stamped t - offset_s (so robot_time = camera_timestamp + time_offset_s, as in API.md)."""

    camera_id: str
    offset_s: float

    def offset_at(self, t_s: float) -> float:
        return self.progress(t_s) * self.offset_s


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class FocalDrift(_Timed):
    """Thermal focal change: fx and fy scale by (1 + relative_change) at full progress."""

    camera_id: str
    relative_change: float

    def scale_at(self, t_s: float) -> float:
        return 1.0 + self.progress(t_s) * self.relative_change


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class TagKnock(_Timed):
    """A tag knocked off its place: moved by ``translation_m`` / ``rotation_rad`` in its frame."""

    tag_id: int
    translation_m: Array = field(default_factory=lambda: np.zeros(3))
    rotation_rad: Array = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        super(TagKnock, self).__post_init__()
        object.__setattr__(self, "translation_m", _vec3(self.translation_m, "translation_m"))
        object.__setattr__(self, "rotation_rad", _vec3(self.rotation_rad, "rotation_rad"))

    def delta(self, t_s: float) -> Array:
        p = self.progress(t_s)
        return make_T(rvec_to_R(p * self.rotation_rad), p * self.translation_m)


Perturbation = MountShift | ClockOffset | FocalDrift | TagKnock


def bump_camera(
    camera_id: str, at_s: float, translation_m: ArrayLike, rotation_rad: ArrayLike
) -> MountShift:
    """A fixed camera knocked at ``at_s``: its mount jumps by the given motion."""
    return MountShift(
        camera_id=camera_id,
        start_s=at_s,
        translation_m=np.asarray(translation_m, float),
        rotation_rad=np.asarray(rotation_rad, float),
    )


def slip_mount(
    camera_id: str,
    start_s: float,
    duration_s: float,
    translation_m: ArrayLike,
    rotation_rad: ArrayLike,
) -> MountShift:
    """A wrist mount slipping: the motion accrues linearly from ``start_s`` over ``duration_s``."""
    return MountShift(
        camera_id=camera_id,
        start_s=start_s,
        duration_s=duration_s,
        translation_m=np.asarray(translation_m, float),
        rotation_rad=np.asarray(rotation_rad, float),
    )
