"""Point-to-point motion of an end effector: a synchronised trapezoidal velocity profile.

Translation moves on a straight line and rotation on the geodesic (slerp), both driven by one
path parameter s in [0, 1], so they start and end together. The profile of s respects both the
linear limits (speed, acceleration of the translation) and the angular ones; a short move never
reaches full speed (a triangular profile).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import R_to_rvec, make_T, rvec_to_R

Array = NDArray[np.float64]

_EPS = 1e-12


@dataclass(frozen=True, slots=True, kw_only=True)
class MotionLimits:
    """Speed and acceleration limits of the end effector (defaults: a cautious cobot)."""

    max_linear_speed_m_s: float = 0.25
    max_angular_speed_rad_s: float = math.radians(60.0)
    linear_accel_m_s2: float = 0.5
    angular_accel_rad_s2: float = math.radians(120.0)

    def __post_init__(self) -> None:
        for name in (
            "max_linear_speed_m_s",
            "max_angular_speed_rad_s",
            "linear_accel_m_s2",
            "angular_accel_rad_s2",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class Motion:
    """One move from ``T_from`` to ``T_to`` starting at ``t_start_s``; ends at ``t_end_s``.

    ``t_stop_s`` is set when the move was stopped early: the pose freezes there.
    """

    t_start_s: float
    T_from: Array = field(repr=False)  # (4, 4)
    T_to: Array = field(repr=False)  # (4, 4)
    duration_s: float
    accel_s: float  # time spent accelerating (= decelerating)
    peak_rate_1_s: float  # peak ds/dt
    t_stop_s: float | None = None

    @property
    def t_end_s(self) -> float:
        end = self.t_start_s + self.duration_s
        return end if self.t_stop_s is None else min(end, self.t_stop_s)

    def progress(self, t_s: float) -> float:
        """Path parameter s in [0, 1] at time ``t_s``."""
        if self.duration_s <= 0:
            return 1.0 if t_s >= self.t_start_s else 0.0
        tau = min(t_s, self.t_end_s) - self.t_start_s
        T, ta, v = self.duration_s, self.accel_s, self.peak_rate_1_s
        if tau <= 0:
            return 0.0
        if tau >= T:
            return 1.0
        a = v / ta if ta > 0 else 0.0
        if tau < ta:
            return 0.5 * a * tau * tau
        if tau <= T - ta:
            return 0.5 * v * ta + v * (tau - ta)
        rest = T - tau
        return 1.0 - 0.5 * a * rest * rest

    def pose(self, t_s: float) -> Array:
        """(4, 4) end-effector pose at ``t_s`` (before the start: ``T_from``)."""
        return interpolate_T(self.T_from, self.T_to, self.progress(t_s))

    def ending_at(self, t_s: float) -> Motion:
        """This motion shifted in time to end at ``t_s`` (a waiting clock woke a hair early)."""
        return Motion(
            t_start_s=t_s - self.duration_s,
            T_from=self.T_from,
            T_to=self.T_to,
            duration_s=self.duration_s,
            accel_s=self.accel_s,
            peak_rate_1_s=self.peak_rate_1_s,
        )

    def stopped_at(self, t_s: float) -> Motion:
        """This motion cut short at ``t_s``."""
        return Motion(
            t_start_s=self.t_start_s,
            T_from=self.T_from,
            T_to=self.T_to,
            duration_s=self.duration_s,
            accel_s=self.accel_s,
            peak_rate_1_s=self.peak_rate_1_s,
            t_stop_s=t_s,
        )


def interpolate_T(T_a: ArrayLike, T_b: ArrayLike, s: float) -> Array:
    """Pose a fraction ``s`` of the way from ``T_a`` to ``T_b`` (lerp + geodesic rotation)."""
    A = np.asarray(T_a, dtype=np.float64)
    B = np.asarray(T_b, dtype=np.float64)
    if s <= 0.0:
        return A.copy()
    if s >= 1.0:
        return B.copy()
    R_ab = A[:3, :3].T @ B[:3, :3]
    R = A[:3, :3] @ rvec_to_R(s * R_to_rvec(R_ab))
    t = (1.0 - s) * A[:3, 3] + s * B[:3, 3]
    return make_T(R, t)


def plan_motion(
    T_from: ArrayLike, T_to: ArrayLike, limits: MotionLimits, t_start_s: float
) -> Motion:
    """The synchronised trapezoidal move from ``T_from`` to ``T_to`` under ``limits``."""
    A = np.asarray(T_from, dtype=np.float64).copy()
    B = np.asarray(T_to, dtype=np.float64).copy()
    distance_m = float(np.linalg.norm(B[:3, 3] - A[:3, 3]))
    angle_rad = float(np.linalg.norm(R_to_rvec(A[:3, :3].T @ B[:3, :3])))
    # Limits on ds/dt and d2s/dt2 that keep both components within theirs.
    rate, accel = math.inf, math.inf
    if distance_m > _EPS:
        rate = min(rate, limits.max_linear_speed_m_s / distance_m)
        accel = min(accel, limits.linear_accel_m_s2 / distance_m)
    if angle_rad > _EPS:
        rate = min(rate, limits.max_angular_speed_rad_s / angle_rad)
        accel = min(accel, limits.angular_accel_rad_s2 / angle_rad)
    if math.isinf(rate):
        return Motion(
            t_start_s=t_start_s, T_from=A, T_to=B, duration_s=0.0, accel_s=0.0, peak_rate_1_s=0.0
        )
    if rate * rate / accel >= 1.0:  # never reaches full speed: triangular profile
        accel_s = math.sqrt(1.0 / accel)
        duration_s = 2.0 * accel_s
        peak = accel * accel_s
    else:
        accel_s = rate / accel
        duration_s = 2.0 * accel_s + (1.0 - rate * accel_s) / rate
        peak = rate
    return Motion(
        t_start_s=t_start_s,
        T_from=A,
        T_to=B,
        duration_s=duration_s,
        accel_s=accel_s,
        peak_rate_1_s=peak,
    )


def move_duration_s(T_from: ArrayLike, T_to: ArrayLike, limits: MotionLimits) -> float:
    """Seconds the move from ``T_from`` to ``T_to`` takes under ``limits``."""
    return plan_motion(T_from, T_to, limits, 0.0).duration_s
