"""The monitors' value types: validation with clear messages, flag rule, units."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry import GeometryError
from service.monitoring import UNITS, FrameTags, RobotTrajectory, exceeds, make_metric


def test_robot_trajectory_checks_every_pose_and_time() -> None:
    T = np.tile(np.eye(4), (5, 1, 1))
    RobotTrajectory(times_s=np.arange(5.0), T_base_ee=T)
    bad = T.copy()
    bad[3, 0, 0] = 1.1
    with pytest.raises(GeometryError, match="orthonormal"):
        RobotTrajectory(times_s=np.arange(5.0), T_base_ee=bad)
    bad = T.copy()
    bad[2, 1, 3] = np.nan
    with pytest.raises(GeometryError, match="finite"):
        RobotTrajectory(times_s=np.arange(5.0), T_base_ee=bad)
    with pytest.raises(ValueError, match="strictly increasing"):
        RobotTrajectory(times_s=np.array([0.0, 1.0, 1.0, 2.0, 3.0]), T_base_ee=T)
    sorted_ = RobotTrajectory.from_states([3.0, 1.0, 1.0, 2.0, 0.0], T)
    assert sorted_.times_s.tolist() == [0.0, 1.0, 2.0, 3.0]


def test_metric_flags_magnitude_over_threshold_and_carries_its_unit() -> None:
    assert exceeds(-6.0, 5.0) and not exceeds(4.9, 5.0) and not exceeds(None, 5.0)
    assert not exceeds(100.0, None)
    m = make_metric("temporal_offset_ms", "wrist", -12.0, 5.0, 30)
    assert m.flagged and m.unit == "ms" and UNITS["ee_projection_px"] == "px"
    with pytest.raises(ValueError, match="unknown metric kind"):
        make_metric("drift", "wrist", 1.0, 1.0, 1)
    with pytest.raises(ValueError, match="finite"):
        make_metric("fixed_tag_drift_mm", "fixed", float("nan"), 2.0, 1)
    with pytest.raises(ValueError, match="finite"):
        FrameTags(camera_id="fixed", timestamp_s=float("inf"))


def _moving(t_real: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses moving 0.1 m/s along x at the real instants ``t_real``."""
    T = np.tile(np.eye(4), (t_real.size, 1, 1))
    T[:, 0, 3] = 0.1 * t_real
    return T


def test_from_arrivals_leaves_out_the_time_a_clock_step_back_covered_twice() -> None:
    real = np.arange(0.0, 10.0, 0.01)  # 100 Hz for 10 s of real time, in arrival order
    stamp = np.where(real < 6.0, real, real - 0.5)  # the clock went back 0.5 s at 6 s
    robot = RobotTrajectory.from_arrivals(stamp, _moving(real))
    assert [(round(c.at_s, 2), round(c.step_s, 2)) for c in robot.clock_steps] == [(5.99, -0.49)]
    # 5.5-5.99 was covered twice: its states are gone and nothing is interpolated across it
    assert not np.any((robot.times_s >= 5.5) & (robot.times_s <= 5.99))
    assert len(robot.gaps_s) == 1
    lo, hi = robot.gaps_s[0]
    assert lo < 5.5 and hi > 5.99 and hi - lo < 0.6
    assert robot.covers([1.0, 9.0]).tolist() == [True, True]
    assert not robot.covers(5.7) and not robot.covers_span(5.0, 6.5)
    # what is kept is each stretch's own motion, unmixed
    kept = robot.T_base_ee[:, 0, 3]
    expected = np.where(robot.times_s < 5.5, 0.1 * robot.times_s, 0.1 * (robot.times_s + 0.5))
    assert np.allclose(kept, expected)
    assert robot.clock_detail()["clock_steps"] == [{"at": 5.99, "step_s": -0.49}]


def test_from_arrivals_treats_a_step_forward_as_missing_data_not_motion() -> None:
    real = np.arange(0.0, 4.0, 0.01)
    stamp = np.where(real < 2.0, real, real + 60.0)
    robot = RobotTrajectory.from_arrivals(stamp, _moving(real))
    assert [round(c.step_s, 2) for c in robot.clock_steps] == [60.01]
    assert robot.times_s.size == real.size  # nothing covered twice, nothing dropped
    assert robot.gaps_s == ((stamp[199], stamp[200]),)
    assert robot.covers([1.0, 63.0]).tolist() == [True, True]
    assert not robot.covers(30.0)


def test_from_arrivals_without_a_step_is_from_states() -> None:
    real = np.arange(0.0, 2.0, 0.01)
    robot = RobotTrajectory.from_arrivals(real, _moving(real))
    assert robot.clock_steps == () and robot.gaps_s == () and robot.clock_detail() == {}
    assert np.array_equal(robot.times_s, RobotTrajectory.from_states(real, _moving(real)).times_s)
    # batches received out of order: a step back, but no time covered twice, nothing dropped
    order = np.concatenate([np.arange(100, 200), np.arange(0, 100)])
    swapped = RobotTrajectory.from_arrivals(real[order], _moving(real)[order])
    assert swapped.times_s.size == real.size and swapped.gaps_s == ()
    assert [round(c.step_s, 2) for c in swapped.clock_steps] == [-1.99]
    with pytest.raises(ValueError, match="finite"):
        RobotTrajectory.from_arrivals([0.0, np.nan], _moving(np.zeros(2)))


def test_from_arrivals_gap_scales_with_a_slow_robots_spacing() -> None:
    real = np.arange(0.0, 20.0, 2.0)  # a state every 2 s: no gap between two of them
    robot = RobotTrajectory.from_arrivals(real, _moving(real))
    assert robot.gaps_s == () and robot.clock_steps == () and bool(robot.covers(9.0))
    fixed = RobotTrajectory.from_arrivals(real, _moving(real), max_gap_s=1.0)
    assert len(fixed.gaps_s) == real.size - 1 and not fixed.covers(9.0)
    with pytest.raises(ValueError, match="positive"):
        RobotTrajectory.from_arrivals(real, _moving(real), max_gap_s=0.0)
