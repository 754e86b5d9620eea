"""An in-process simulated robot: realistic motion times on an injectable clock, faults on demand.

Given a ``SimClock``, a move advances simulated time by its duration instead of sleeping, so a
20-pose run takes milliseconds of wall time and reports the minutes it would take on a real arm.
Every motion is kept, so ``pose_at(t)`` answers "where was the end effector at time t" (what a
renderer needs for frames taken while the robot moves).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import (
    InvalidPose,
    PoseUnreachable,
    RobotFault,
    RobotRejected,
    RobotStopped,
    RobotTimeout,
)
from service.geometry import GeometryError, make_T, validate_T
from service.robots.clock import Clock, WallClock
from service.robots.motion import Motion, MotionLimits, plan_motion
from service.robots.protocol import RobotState

Array = NDArray[np.float64]

# A reachable, camera-friendly home: 0.5 m in front of the base, 0.4 m up, tool pointing down.
DEFAULT_HOME_T_BASE_EE: Array = make_T(np.diag([1.0, -1.0, -1.0]), [0.5, 0.0, 0.4])


@dataclass(frozen=True, slots=True, kw_only=True)
class ReachLimits:
    """Where the end effector can go: a shell around ``origin_m`` and an optional height band."""

    max_reach_m: float
    min_reach_m: float = 0.0
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    z_min_m: float | None = None
    z_max_m: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_reach_m) and self.max_reach_m > 0):
            raise ValueError(f"max_reach_m must be a positive number, got {self.max_reach_m!r}")
        if not 0 <= self.min_reach_m < self.max_reach_m:
            raise ValueError(f"min_reach_m must lie in [0, max_reach_m), got {self.min_reach_m!r}")

    def why_unreachable(self, T_base_ee: Array) -> str | None:
        """None if reachable, else a sentence saying which limit the pose breaks."""
        p = T_base_ee[:3, 3]
        xyz = f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"
        r = float(np.linalg.norm(p - np.asarray(self.origin_m)))
        if r > self.max_reach_m:
            return f"the end effector at {xyz} is {r:.3f} m from the robot, beyond its reach of {self.max_reach_m:.3f} m"
        if r < self.min_reach_m:
            return f"the end effector at {xyz} is {r:.3f} m from the robot, inside its minimum reach of {self.min_reach_m:.3f} m"
        if self.z_min_m is not None and p[2] < self.z_min_m:
            return f"the end effector at {xyz} is below the lowest allowed height z = {self.z_min_m:.3f} m"
        if self.z_max_m is not None and p[2] > self.z_max_m:
            return f"the end effector at {xyz} is above the highest allowed height z = {self.z_max_m:.3f} m"
        return None


@dataclass(slots=True, kw_only=True)
class Faults:
    """Injected faults by move number (1-based, counting every move asked for)."""

    fail_on_move: set[int] = field(default_factory=set)
    hang_on_move: set[int] = field(default_factory=set)


class SimRobot:
    """A simulated arm behind the robot adapter protocol.

    ``move`` plans a synchronised trapezoidal motion, waits its duration on ``clock`` (a
    ``SimClock`` advances instead of sleeping) and returns the final state. ``stop`` freezes the
    arm where it is (an instant stop: braking distance is not modelled) and ends a move in
    progress with ``RobotStopped``. A move that would outlast ``move_timeout_s`` (a hang, or
    limits too slow for the distance) waits that long, stops the arm and raises ``RobotTimeout``,
    as the HTTP adapter does.
    """

    def __init__(
        self,
        *,
        T_base_ee: ArrayLike | None = None,
        clock: Clock | None = None,
        limits: MotionLimits | None = None,
        reach: ReachLimits | None = None,
        move_timeout_s: float = 120.0,
        fail_on_move: int | None = None,
        hang_on_move: int | None = None,
        history: int = 100_000,
    ) -> None:
        if not (math.isfinite(move_timeout_s) and move_timeout_s > 0):
            raise ValueError(f"move_timeout_s must be a positive number, got {move_timeout_s!r}")
        self.clock: Clock = clock if clock is not None else WallClock()
        self.limits = limits if limits is not None else MotionLimits()
        self.reach = reach
        self.move_timeout_s = float(move_timeout_s)
        self.faults = Faults()
        if fail_on_move is not None:
            self.faults.fail_on_move.add(fail_on_move)
        if hang_on_move is not None:
            self.faults.hang_on_move.add(hang_on_move)
        T0 = DEFAULT_HOME_T_BASE_EE if T_base_ee is None else T_base_ee
        self._T_initial = validate_T(T0).copy()
        self._motions: deque[Motion] = deque(maxlen=history)
        self._lock = threading.Lock()
        self._stop_event = threading.Event()
        self._active_move: int | None = None  # the move a call is executing, if any
        self._hanging = False
        self.moves_requested = 0
        self.moves_completed = 0
        self.stop_times_s: list[float] = []

    # -- the protocol -------------------------------------------------------------------------

    def state(self) -> RobotState:
        with self._lock:
            now = self.clock.now()
            return RobotState(
                timestamp_s=now, T_base_ee=self._pose_at_locked(now), moving=self._moving(now)
            )

    def move(self, T_base_ee: ArrayLike) -> RobotState:
        try:
            target = validate_T(T_base_ee).copy()
        except GeometryError as e:
            raise InvalidPose(f"move target: {e}") from None
        with self._lock:
            now = self.clock.now()
            if self._active_move is not None:
                raise RobotRejected("the robot is already executing a move; wait or stop it first")
            self.moves_requested += 1
            n = self.moves_requested
            if n in self.faults.fail_on_move:
                raise RobotFault(
                    f"simulated robot fault on move {n} (injected); the robot did not move",
                    details={"move": n},
                )
            if self.reach is not None and (why := self.reach.why_unreachable(target)):
                raise PoseUnreachable(
                    f"move {n} refused: {why}; choose a pose inside the workspace",
                    details={"move": n},
                )
            hang = n in self.faults.hang_on_move
            self._stop_event.clear()
            self._active_move = n
            self._hanging = hang
            duration_s = math.inf
            if not hang:
                motion = plan_motion(self._pose_at_locked(now), target, self.limits, now)
                self._motions.append(motion)
                duration_s = motion.duration_s
            wait_s = min(duration_s, self.move_timeout_s)
        try:
            stopped = self.clock.wait(self._stop_event, wait_s)
            if stopped:
                raise RobotStopped(f"move {n} was stopped before it finished", details={"move": n})
            if duration_s > self.move_timeout_s:
                self._halt()
                cause = "the robot hung (injected)" if hang else "the motion is too long"
                raise RobotTimeout(
                    f"move {n} did not finish within {self.move_timeout_s:g} s ({cause}); "
                    "the robot was stopped",
                    details={"move": n, "timeout_s": self.move_timeout_s},
                )
        finally:
            with self._lock:
                if self._active_move == n:
                    self._active_move = None
                    self._hanging = False
        with self._lock:
            self.moves_completed += 1
            now = self.clock.now()
            last = self._motions[-1] if self._motions else None
            if last is not None and last.t_stop_s is None and now < last.t_end_s:
                # A real clock's wait can return microseconds before the end: the move is done.
                self._motions[-1] = last.ending_at(now)
            return RobotState(
                timestamp_s=now, T_base_ee=self._pose_at_locked(now), moving=self._moving(now)
            )

    def stop(self) -> None:
        with self._lock:
            self.stop_times_s.append(self.clock.now())
        self._halt()

    # -- for renderers, tests and benchmarks ---------------------------------------------------

    def pose_at(self, t_s: float) -> Array:
        """(4, 4) end-effector pose at robot time ``t_s`` (past, present or planned)."""
        with self._lock:
            return self._pose_at_locked(t_s)

    def fail_next_move(self) -> None:
        """Make the next move fail (RobotFault) without moving."""
        with self._lock:
            self.faults.fail_on_move.add(self.moves_requested + 1)

    def hang_next_move(self) -> None:
        """Make the next move hang until stopped or ``move_timeout_s`` passes."""
        with self._lock:
            self.faults.hang_on_move.add(self.moves_requested + 1)

    # -- internals ----------------------------------------------------------------------------

    def _halt(self) -> None:
        """Freeze the arm where it is now and wake a move that is waiting."""
        with self._lock:
            now = self.clock.now()
            if self._motions and self._motions[-1].t_end_s > now:
                self._motions[-1] = self._motions[-1].stopped_at(now)
            self._active_move = None
            self._hanging = False
            self._stop_event.set()

    def _moving(self, now: float) -> bool:
        if self._hanging:
            return True
        return bool(self._motions) and self._motions[-1].t_end_s > now

    def _pose_at_locked(self, t_s: float) -> Array:
        if not self._motions:
            return self._T_initial.copy()
        if t_s >= self._motions[-1].t_start_s:
            return self._motions[-1].pose(t_s)
        starts = [m.t_start_s for m in self._motions]
        i = bisect.bisect_right(starts, t_s) - 1
        if i < 0:
            if len(self._motions) == self._motions.maxlen:
                raise ValueError(
                    f"t = {t_s:.6f} s is before the oldest motion the simulated robot keeps"
                )
            return self._motions[0].T_from.copy()
        return self._motions[i].pose(t_s)
