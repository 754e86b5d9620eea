"""End-effector motion: smooth recording motions and recalibration pose sets.

A ``Trajectory`` is a set of keyframes (times, poses); between two keyframes the pose follows
a minimum-jerk profile (zero velocity and acceleration at each keyframe), interpolating
translation linearly and rotation along the geodesic. Recording motions alternate phases:
``still`` (holding a pose), ``normal`` and ``fast`` (speeds set by the caller).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import interpolate_poses, invert, make_T, rotation_angle_rad, rvec_to_R
from service.vision.camera import CameraModel

Array = NDArray[np.float64]
Phase = Literal["still", "normal", "fast"]


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> Array:
    """(4, 4) T_base_cam of an OpenCV camera at ``eye`` looking at ``target`` (z forward,
    image up towards ``up`` where possible)."""
    e = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - e
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.column_stack([x, y, z]), e)


def _min_jerk(s: Array) -> Array:
    return np.asarray(s**3 * (10 - 15 * s + 6 * s * s))


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Trajectory:
    """times_s: (K,) increasing; poses: (K, 4, 4) T_base_ee at those times; phases: (K-1,)."""

    times_s: Array
    poses: Array
    phases: tuple[Phase, ...] = ()

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=np.float64)
        P = np.asarray(self.poses, dtype=np.float64)
        if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("a trajectory needs at least 2 strictly increasing keyframe times")
        if P.shape != (len(t), 4, 4):
            raise ValueError("poses must be (K, 4, 4), one per keyframe time")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "poses", P)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0])

    def pose(self, t_s: float) -> Array:
        """(4, 4) T_base_ee at ``t_s`` (held at the ends outside the keyframes)."""
        t = float(np.clip(t_s, self.times_s[0], self.times_s[-1]))
        k = int(
            np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0, len(self.times_s) - 2)
        )
        t0, t1 = self.times_s[k], self.times_s[k + 1]
        s = float(_min_jerk(np.array((t - t0) / (t1 - t0))))
        return np.asarray(interpolate_poses([0.0, 1.0], self.poses[k : k + 2], [s])[0])

    def phase(self, t_s: float) -> Phase:
        """Which phase the motion is in at ``t_s``."""
        if not self.phases:
            return "normal"
        k = int(
            np.clip(np.searchsorted(self.times_s, t_s, side="right") - 1, 0, len(self.phases) - 1)
        )
        return self.phases[k]

    def speed_m_s(self, t_s: float, dt_s: float = 1e-3) -> float:
        """Translational speed of the end effector at ``t_s`` (central difference)."""
        a, b = self.pose(t_s - dt_s / 2), self.pose(t_s + dt_s / 2)
        return float(np.linalg.norm(b[:3, 3] - a[:3, 3]) / dt_s)


def recording_motion(
    home: ArrayLike,
    rng: np.random.Generator,
    *,
    duration_s: float,
    speed_m_s: float = 0.15,
    fast_speed_m_s: float = 0.6,
    reach_m: float = 0.12,
    max_rotation_rad: float = 0.35,
    still_s: tuple[float, float] = (0.5, 2.0),
    phase_weights: tuple[float, float, float] = (0.25, 0.55, 0.2),
) -> Trajectory:
    """A data-collection motion around ``home`` (T_base_ee): waypoints within ``reach_m`` and
    ``max_rotation_rad`` of home, visited at ``speed_m_s`` (normal) or ``fast_speed_m_s``
    (fast), with still phases of ``still_s`` seconds in between. Peak speed of a minimum-jerk
    segment is 1.875 x its mean, the mean being the requested speed."""
    H = np.asarray(home, dtype=np.float64)
    if duration_s <= 0 or speed_m_s <= 0 or fast_speed_m_s <= 0:
        raise ValueError("duration and speeds must be positive")
    times, poses, phases = [0.0], [H], []
    current = H
    while times[-1] < duration_s:
        phase: Phase = rng.choice(np.array(["still", "normal", "fast"]), p=phase_weights).item()
        if phase == "still":
            times.append(times[-1] + rng.uniform(*still_s))
            poses.append(current)
        else:
            offset = rng.uniform(-reach_m, reach_m, 3)
            rot = rng.normal(size=3)
            rot *= rng.uniform(0, max_rotation_rad) / np.linalg.norm(rot)
            nxt = H @ make_T(rvec_to_R(rot), offset)
            dist = float(np.linalg.norm(nxt[:3, 3] - current[:3, 3]))
            v = speed_m_s if phase == "normal" else fast_speed_m_s
            times.append(times[-1] + max(dist / v, 0.2))
            poses.append(nxt)
            current = nxt
        phases.append(phase)
    return Trajectory(times_s=np.array(times), poses=np.stack(poses), phases=tuple(phases))


def recalibration_poses(
    T_base_board_centre: ArrayLike,
    T_ee_camera: ArrayLike,
    camera: CameraModel,
    rng: np.random.Generator,
    *,
    n: int = 15,
    distance_m: tuple[float, float] = (0.35, 0.6),
    max_tilt_rad: float = np.deg2rad(40.0),
    max_roll_rad: float = np.deg2rad(90.0),
    board_points_board: ArrayLike | None = None,
    T_base_board: ArrayLike | None = None,
    min_pair_rotation_rad: float = np.deg2rad(90.0),
    max_tries: int = 2000,
) -> list[Array]:
    """``n`` end-effector poses (T_base_ee) whose wrist camera looks at the board from
    ``distance_m``, tilted up to ``max_tilt_rad`` from the board normal and rolled up to
    ``max_roll_rad`` about its axis, with the whole board in view when ``board_points_board``
    (and ``T_base_board``) are given. The set's largest pairwise rotation is at least
    ``min_pair_rotation_rad`` (resampled until it is).

    ``T_base_board_centre``: a frame at the board's centre whose z is the board's outward
    normal (towards the cameras)."""
    C = np.asarray(T_base_board_centre, dtype=np.float64)
    X = np.asarray(T_ee_camera, dtype=np.float64)
    pts = None if board_points_board is None else np.asarray(board_points_board, np.float64)
    T_bb = None if T_base_board is None else np.asarray(T_base_board, np.float64)
    for _ in range(20):
        out: list[Array] = []
        tries = 0
        while len(out) < n and tries < max_tries:
            tries += 1
            tilt = np.sqrt(rng.uniform(0, 1)) * max_tilt_rad
            az = rng.uniform(0, 2 * np.pi)
            d = rng.uniform(*distance_m)
            direction = np.array(
                [np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)]
            )
            eye = C[:3, :3] @ (direction * d) + C[:3, 3]
            aim = C[:3, 3] + C[:3, :3] @ np.append(rng.uniform(-0.02, 0.02, 2), 0.0)
            T_base_cam = look_at(eye, aim, up=C[:3, :3] @ np.array([0.0, 1.0, 0.0]))
            T_base_cam = T_base_cam @ make_T(
                rvec_to_R([0, 0, rng.uniform(-max_roll_rad, max_roll_rad)]), np.zeros(3)
            )
            if pts is not None and T_bb is not None:
                p_cam = invert(T_base_cam) @ T_bb
                p = pts @ p_cam[:3, :3].T + p_cam[:3, 3]
                px = camera.project(p)
                margin = 20.0
                if not (
                    np.all(np.isfinite(px))
                    and np.all((px[:, 0] > margin) & (px[:, 0] < camera.width - margin))
                    and np.all((px[:, 1] > margin) & (px[:, 1] < camera.height - margin))
                ):
                    continue
            out.append(T_base_cam @ invert(X))
        if len(out) < n:
            raise ValueError(
                f"could not place {n} poses with the whole board in view; "
                "widen distance_m or lower the tilt"
            )
        worst = max(
            rotation_angle_rad(a[:3, :3], b[:3, :3])
            for i, a in enumerate(out)
            for b in out[i + 1 :]
        )
        if worst >= min_pair_rotation_rad:
            return out
    raise ValueError("could not reach the requested rotational diversity; raise max_roll_rad")
