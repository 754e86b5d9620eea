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
