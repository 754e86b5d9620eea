"""The in-process simulated robot: motion times, interpolation, stop, faults, reach."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np
import pytest

from service.errors import (
    InvalidPose,
    PoseUnreachable,
    RobotError,
    RobotFault,
    RobotRejected,
    RobotStopped,
    RobotTimeout,
)
from service.geometry import make_T, rotation_angle_rad, rvec_to_R
from service.robots import (
    DEFAULT_HOME_T_BASE_EE,
    MotionLimits,
    ReachLimits,
    RobotAdapter,
    ScaledClock,
    SimClock,
    SimRobot,
    move_duration_s,
)

HOME = DEFAULT_HOME_T_BASE_EE
LIMITS = MotionLimits()  # 0.25 m/s, 0.5 m/s^2, 60 deg/s, 120 deg/s^2


def shifted(dx_m: float = 0.0, dy_m: float = 0.0, dz_m: float = 0.0) -> np.ndarray:
    T = HOME.copy()
    T[:3, 3] += [dx_m, dy_m, dz_m]
    return T


def rotated(angle_rad: float, axis: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    T = HOME.copy()
    T[:3, :3] = T[:3, :3] @ rvec_to_R(np.asarray(axis) * angle_rad)
    return T


def trapezoid_s(distance: float, v_max: float, a_max: float) -> float:
    """Time of a 1-D rest-to-rest move (textbook: triangular if v_max is never reached)."""
    if distance <= v_max * v_max / a_max:
        return 2.0 * math.sqrt(distance / a_max)
    return distance / v_max + v_max / a_max


def test_the_sim_robot_is_a_robot_adapter() -> None:
    robot: RobotAdapter = SimRobot(clock=SimClock())
    assert robot.state().moving is False


@pytest.mark.parametrize("distance_m", [0.02, 0.125, 0.5, 1.0])
def test_linear_move_time_follows_the_trapezoid(distance_m: float) -> None:
    clock = SimClock(start_s=100.0)
    robot = SimRobot(clock=clock)
    state = robot.move(shifted(dy_m=distance_m))
    expected_s = trapezoid_s(distance_m, 0.25, 0.5)
    assert clock.now() - 100.0 == pytest.approx(expected_s, rel=1e-12)
    assert state.timestamp_s == clock.now()
    assert state.moving is False
    np.testing.assert_allclose(state.T_base_ee, shifted(dy_m=distance_m), atol=1e-12)


@pytest.mark.parametrize("angle_deg", [10.0, 90.0, 170.0])
def test_rotation_time_follows_the_angular_limits(angle_deg: float) -> None:
    T_to = rotated(math.radians(angle_deg), axis=(1.0, 0.0, 0.0))
    expected_s = trapezoid_s(math.radians(angle_deg), math.radians(60), math.radians(120))
    assert move_duration_s(HOME, T_to, LIMITS) == pytest.approx(expected_s, rel=1e-12)


def test_a_combined_move_takes_as_long_as_its_slowest_part() -> None:
    # 0.5 m (2.5 s alone) with 90 deg (2.0 s alone): the translation sets the pace.
    T_to = rotated(math.radians(90.0))
    T_to[:3, 3] += [0.0, 0.5, 0.0]
    assert move_duration_s(HOME, T_to, LIMITS) >= 2.5 - 1e-12
    fast = MotionLimits(max_linear_speed_m_s=1.0, linear_accel_m_s2=4.0)
    # With a fast arm the rotation (2.0 s) dominates.
    assert move_duration_s(HOME, T_to, fast) == pytest.approx(2.0, rel=1e-9)


def test_pose_during_a_move_is_on_the_path_and_within_the_limits() -> None:
    clock = SimClock()
    robot = SimRobot(clock=clock)
    T_to = rotated(math.radians(75.0), axis=(0.0, 1.0, 0.0))
    T_to[:3, 3] += [0.2, -0.3, 0.1]
    robot.move(T_to)
    duration_s = clock.now()
    times_s = np.linspace(0.0, duration_s, 401)
    poses = np.stack([robot.pose_at(t) for t in times_s])  # (N, 4, 4)
    dt = times_s[1] - times_s[0]
    speed_m_s = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / dt
    rate_rad_s = (
        np.array(
            [
                rotation_angle_rad(a, b)
                for a, b in zip(poses[:-1, :3, :3], poses[1:, :3, :3], strict=True)
            ]
        )
        / dt
    )
    assert speed_m_s.max() <= 0.25 * (1 + 1e-6)
    assert rate_rad_s.max() <= math.radians(60) * (1 + 1e-6)
    # Straight line: every position lies on the segment between the two ends (within 1 nm).
    p0, p1 = HOME[:3, 3], T_to[:3, 3]
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    off_line = poses[:, :3, 3] - p0 - np.outer((poses[:, :3, 3] - p0) @ u, u)
    assert np.abs(off_line).max() < 1e-9
    # Symmetric profile: half-way in time is half-way in space and in angle.
    mid = robot.pose_at(duration_s / 2)
    np.testing.assert_allclose(mid[:3, 3], (p0 + p1) / 2, atol=1e-9)
    assert rotation_angle_rad(HOME[:3, :3], mid[:3, :3]) == pytest.approx(math.radians(37.5))
    # Before the first move: home; after: the target.
    np.testing.assert_allclose(robot.pose_at(-5.0), HOME)
    np.testing.assert_allclose(robot.pose_at(duration_s + 10.0), T_to, atol=1e-12)


def test_pose_history_answers_for_earlier_moves() -> None:
    clock = SimClock()
    robot = SimRobot(clock=clock)
    robot.move(shifted(dx_m=0.1))
    t_first_end = clock.now()
    clock.sleep(1.0)  # a settle wait
    robot.move(shifted(dz_m=0.1))
    np.testing.assert_allclose(robot.pose_at(t_first_end + 0.5), shifted(dx_m=0.1), atol=1e-12)
    np.testing.assert_allclose(robot.pose_at(clock.now()), shifted(dz_m=0.1), atol=1e-12)


class HookClock(SimClock):
    """A SimClock that calls ``hook`` half-way through the next wait (another 'thread')."""

    def __init__(self) -> None:
        super().__init__()
        self.hook: Callable[[], None] | None = None

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        hook, self.hook = self.hook, None
        if hook is None:
            return super().wait(event, timeout_s)
        self.advance(timeout_s / 2)
        hook()
        if event.is_set():
            return True
        self.advance(timeout_s / 2)
        return event.is_set()


def test_state_mid_move_says_moving_and_stop_freezes_the_arm() -> None:
    clock = HookClock()
    robot = SimRobot(clock=clock)
    seen = []

    def peek_then_stop() -> None:
        seen.append(robot.state())
        robot.stop()

    clock.hook = peek_then_stop
    with pytest.raises(RobotStopped, match="move 1 was stopped"):
        robot.move(shifted(dx_m=0.5))
    assert seen[0].moving is True
    np.testing.assert_allclose(seen[0].T_base_ee[:3, 3], HOME[:3, 3] + [0.25, 0, 0], atol=1e-9)
    clock.advance(10.0)
    after = robot.state()
    assert after.moving is False
    np.testing.assert_allclose(after.T_base_ee, seen[0].T_base_ee, atol=1e-12)
    assert robot.stop_times_s == [seen[0].timestamp_s]
    robot.move(HOME)  # a stopped robot takes the next move
    np.testing.assert_allclose(robot.state().T_base_ee, HOME, atol=1e-12)


def test_a_second_move_while_busy_is_rejected() -> None:
    clock = HookClock()
    robot = SimRobot(clock=clock)
    errors: list[RobotError] = []

    def second_move() -> None:
        try:
            robot.move(HOME)
        except RobotError as e:
            errors.append(e)

    clock.hook = second_move
    robot.move(shifted(dx_m=0.2))
    assert isinstance(errors[0], RobotRejected)
    assert "already executing a move" in errors[0].message


def test_fail_on_move_n_fails_that_move_only_and_does_not_move() -> None:
    clock = SimClock()
    robot = SimRobot(clock=clock, fail_on_move=2)
    robot.move(shifted(dx_m=0.1))
    t = clock.now()
    with pytest.raises(RobotFault, match="fault on move 2") as info:
        robot.move(shifted(dx_m=0.2))
    assert info.value.details == {"move": 2}
    assert clock.now() == t
    np.testing.assert_allclose(robot.state().T_base_ee, shifted(dx_m=0.1), atol=1e-12)
    robot.move(shifted(dx_m=0.2))
    assert robot.moves_requested == 3 and robot.moves_completed == 2


def test_a_hang_times_out_on_the_simulated_clock() -> None:
    clock = SimClock()
    robot = SimRobot(clock=clock, hang_on_move=1, move_timeout_s=30.0)
    with pytest.raises(RobotTimeout, match=r"move 1 did not finish within 30 s \(the robot hung"):
        robot.move(shifted(dx_m=0.1))
    assert clock.now() == 30.0
    assert robot.state().moving is False
    np.testing.assert_allclose(robot.state().T_base_ee, HOME)
    robot.hang_next_move()
    with pytest.raises(RobotTimeout):
        robot.move(shifted(dx_m=0.1))
    robot.fail_next_move()
    with pytest.raises(RobotFault):
        robot.move(shifted(dx_m=0.1))


def test_a_move_longer_than_the_timeout_stops_part_way() -> None:
    clock = SimClock()
    robot = SimRobot(clock=clock, move_timeout_s=1.0)
    with pytest.raises(RobotTimeout, match="the motion is too long"):
        robot.move(shifted(dx_m=1.0))  # 4.5 s
    x_m = robot.state().T_base_ee[0, 3] - HOME[0, 3]
    assert 0.0 < x_m < 1.0
    clock.advance(5.0)
    assert robot.state().T_base_ee[0, 3] - HOME[0, 3] == pytest.approx(x_m, abs=1e-12)


def test_reach_limits_refuse_poses_outside_the_workspace() -> None:
    reach = ReachLimits(max_reach_m=0.85, min_reach_m=0.15, z_min_m=0.02)
    robot = SimRobot(clock=SimClock(), reach=reach)
    with pytest.raises(
        PoseUnreachable, match=r"1\.077 m from the robot, beyond its reach of 0\.850"
    ):
        robot.move(shifted(dx_m=0.5))
    with pytest.raises(PoseUnreachable, match="below the lowest allowed height"):
        robot.move(shifted(dz_m=-0.39))
    with pytest.raises(PoseUnreachable, match="inside its minimum reach"):
        robot.move(make_T(np.eye(3), [0.05, 0.0, 0.05]))
    np.testing.assert_allclose(robot.state().T_base_ee, HOME)
    robot.move(shifted(dx_m=0.1))


def test_an_invalid_target_is_bad_input() -> None:
    robot = SimRobot(clock=SimClock())
    bad = HOME.copy()
    bad[0, 0] = 2.0
    with pytest.raises(InvalidPose, match="not orthonormal"):
        robot.move(bad)
    assert robot.moves_requested == 0


def test_clock_and_limit_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="max_linear_speed_m_s"):
        MotionLimits(max_linear_speed_m_s=0.0)
    with pytest.raises(ValueError, match="time scale"):
        ScaledClock(0.0)
    with pytest.raises(ValueError, match="cannot go back"):
        SimClock().advance(-1.0)
    with pytest.raises(ValueError, match="move_timeout_s"):
        SimRobot(move_timeout_s=math.inf)


class EarlyClock(SimClock):
    """A clock whose waits wake 5 us early, as real event waits can."""

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        self.advance(max(0.0, timeout_s - 5e-6))
        return event.is_set()


def test_a_move_is_done_when_the_wait_wakes_a_hair_early() -> None:
    robot = SimRobot(clock=EarlyClock())
    state = robot.move(shifted(dx_m=0.2))
    assert state.moving is False
    np.testing.assert_allclose(state.T_base_ee, shifted(dx_m=0.2), atol=1e-12)
    assert robot.state().moving is False
