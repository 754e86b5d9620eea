"""Drift and clock monitors: pure functions over detections, robot states and a calibration.

Every monitor returns a :class:`Metric` (API.md's metric kinds); flags are ``|value| >
threshold``. The calibration is read through structural protocols, so
``service.calibration.model.CameraCalibration`` and ``TagReference`` go in as they are.
"""

from service.monitoring.episode import EeTag, EpisodeAnalysis, Thresholds, analyze_episode
from service.monitoring.fixed import (
    camera_motion,
    ee_projection,
    ee_tag_temporal_offset,
    establish_camera_references,
    fixed_tag_drift,
    observed_tag_poses,
)
from service.monitoring.led import (
    LedRegion,
    led_intensity,
    led_transition_intervals,
    led_transitions,
    temporal_skews,
)
from service.monitoring.poses import average_pose, camera_pose_from_tags
from service.monitoring.types import (
    UNITS,
    CameraCalibrationLike,
    ClockStep,
    EstablishedReference,
    FrameTags,
    Metric,
    RobotTrajectory,
    TagReferenceLike,
    exceeds,
    make_metric,
)
from service.monitoring.wrist import (
    align_clock,
    camera_positions_from_tags,
    establish_rig_references,
    temporal_offset,
    wrist_discrepancy,
    wrist_discrepancy_window,
)

__all__ = [
    "UNITS",
    "CameraCalibrationLike",
    "ClockStep",
    "EeTag",
    "EpisodeAnalysis",
    "EstablishedReference",
    "FrameTags",
    "LedRegion",
    "Metric",
    "RobotTrajectory",
    "TagReferenceLike",
    "Thresholds",
    "align_clock",
    "analyze_episode",
    "average_pose",
    "camera_motion",
    "camera_pose_from_tags",
    "camera_positions_from_tags",
    "ee_projection",
    "ee_tag_temporal_offset",
    "establish_camera_references",
    "establish_rig_references",
    "exceeds",
    "fixed_tag_drift",
    "led_intensity",
    "led_transition_intervals",
    "led_transitions",
    "make_metric",
    "observed_tag_poses",
    "temporal_offset",
    "temporal_skews",
    "wrist_discrepancy",
    "wrist_discrepancy_window",
]
