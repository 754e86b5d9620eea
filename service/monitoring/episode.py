"""One episode's analysis: every monitor that applies to each camera, with references.

This is the pure half of flow 3 in ARCHITECTURE.md: the caller (the daemon's episode analysis)
loads the pinned version, the episode's detections and robot states and the wrist history,
calls :func:`analyze_episode`, and stores the metrics, the flag and any references established.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from service.monitoring.fixed import (
    PARENT_BASE,
    camera_motion,
    ee_projection,
    ee_tag_temporal_offset,
    establish_camera_references,
    fixed_tag_drift,
)
from service.monitoring.types import (
    CameraCalibrationLike,
    EstablishedReference,
    FrameTags,
    Metric,
    RobotTrajectory,
    TagReferenceLike,
)
from service.monitoring.wrist import (
    PARENT_EE,
    establish_rig_references,
    temporal_offset,
    wrist_discrepancy,
    wrist_discrepancy_window,
)

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class Thresholds:
    """The rig's ``thresholds`` (API.md); None leaves a metric unflagged (diagnostic only)."""

    fixed_tag_drift_mm: float = 2.0
    camera_shift_mm: float | None = None
    camera_rotation_deg: float | None = None
    wrist_discrepancy_mm: float = 3.0
    wrist_window_episodes: int = 10
    temporal_offset_ms: float = 5.0
    ee_projection_px: float | None = None

    def __post_init__(self) -> None:
        if self.wrist_window_episodes < 1:
            raise ValueError("wrist_window_episodes must be at least 1")
        for name in ("fixed_tag_drift_mm", "wrist_discrepancy_mm", "temporal_offset_ms"):
            if not getattr(self, name) > 0:
                raise ValueError(f"threshold {name} must be positive")


@dataclass(frozen=True, slots=True, kw_only=True)
class EeTag:
    """The tag on the end effector that fixed cameras may see: ``T_ee_tag`` (4, 4)."""

    tag_id: int
    size_m: float
    T_ee_tag: Array = field(repr=False)


@dataclass(frozen=True, slots=True, kw_only=True)
class EpisodeAnalysis:
    """Metrics of one episode, whether any is flagged, and references it established."""

    metrics: tuple[Metric, ...]
    flagged: bool
    references_established: tuple[EstablishedReference, ...] = ()


def _mark(m: Metric, established: bool) -> Metric:
    if not established:
        return m
    return dataclasses.replace(m, detail={**m.detail, "reference_established": True})


def _with_clock(m: Metric, robot: RobotTrajectory) -> Metric:
    """A metric that used the robot states, saying where the robot's clock jumped."""
    extra = robot.clock_detail()
    return dataclasses.replace(m, detail={**m.detail, **extra}) if extra else m


def analyze_episode(
    cals: Sequence[CameraCalibrationLike],
    frames: Sequence[FrameTags],
    robot: RobotTrajectory | None,
    references: Sequence[TagReferenceLike],
    *,
    fixed_tag_ids: frozenset[int],
    thresholds: Thresholds,
    ee_tag: EeTag | None = None,
    wrist_history_mm: Mapping[str, Sequence[float | None]] | None = None,
    min_reference_frames: int = 3,
) -> EpisodeAnalysis:
    """Run every applicable monitor over one episode.

    ``references``: the pinned version's tag references. A fixed camera without references of
    its own gets them from this episode, as does the rig (``camera_id`` None) when it has none
    for the fixed tags; metrics computed against freshly established references say
    ``detail.reference_established``. ``wrist_history_mm``: per wrist camera, the
    ``wrist_discrepancy_mm`` values of earlier episodes pinned to the same version, oldest
    first (the window metric appends this episode's). Cameras on other parents (a link, another
    camera) get no metrics here. Fixed cameras get ``fixed_tag_drift_mm``, ``camera_shift_mm``,
    ``camera_rotation_deg`` and, with ``ee_tag`` and robot states, ``ee_projection_px`` and
    ``temporal_offset_ms`` (when they saw the ee tag); wrist cameras, with robot states,
    ``wrist_discrepancy_mm``, ``wrist_discrepancy_window_mm`` and ``temporal_offset_ms``.
    The metrics that used the robot states carry ``detail.clock_steps`` and
    ``detail.robot_state_gaps_s`` when ``robot`` records jumps of its clock
    (:meth:`RobotTrajectory.from_arrivals`).
    """
    refs: list[TagReferenceLike] = list(references)
    established: list[EstablishedReference] = []
    history = wrist_history_mm or {}

    rig_ids = {r.tag_id for r in refs if r.camera_id is None}
    rig_new = False
    if not rig_ids & fixed_tag_ids:
        new = establish_rig_references(
            cals, frames, robot, tag_ids=fixed_tag_ids, min_frames=min_reference_frames
        )
        established += new
        refs += new
        rig_new = bool(new)

    metrics: list[Metric] = []
    for cal in cals:
        if cal.parent == PARENT_BASE:
            own = [r for r in refs if r.camera_id == cal.camera_id and r.tag_id in fixed_tag_ids]
            fresh = False
            if not own:
                new = establish_camera_references(
                    cal, frames, tag_ids=fixed_tag_ids, min_frames=min_reference_frames
                )
                established += new
                refs += new
                fresh = bool(new)
            drift = fixed_tag_drift(cal, frames, refs, threshold_mm=thresholds.fixed_tag_drift_mm)
            shift, rot = camera_motion(
                cal,
                frames,
                refs,
                shift_threshold_mm=thresholds.camera_shift_mm,
                rotation_threshold_deg=thresholds.camera_rotation_deg,
            )
            metrics += [_mark(m, fresh) for m in (drift, shift, rot)]
            if ee_tag is not None and robot is not None:
                proj = ee_projection(
                    cal,
                    frames,
                    robot,
                    ee_tag_id=ee_tag.tag_id,
                    ee_tag_size_m=ee_tag.size_m,
                    T_ee_tag=ee_tag.T_ee_tag,
                    threshold_px=thresholds.ee_projection_px,
                )
                if proj.value is not None:
                    metrics.append(_with_clock(proj, robot))
                    metrics.append(
                        _with_clock(
                            ee_tag_temporal_offset(
                                cal,
                                frames,
                                robot,
                                ee_tag_id=ee_tag.tag_id,
                                T_ee_tag=ee_tag.T_ee_tag,
                                threshold_ms=thresholds.temporal_offset_ms,
                            ),
                            robot,
                        )
                    )
        elif cal.parent == PARENT_EE and robot is not None:
            d = wrist_discrepancy(
                cal, frames, robot, refs, threshold_mm=thresholds.wrist_discrepancy_mm
            )
            window = wrist_discrepancy_window(
                cal.camera_id,
                [*history.get(cal.camera_id, ()), d.value],
                window=thresholds.wrist_window_episodes,
                threshold_mm=thresholds.wrist_discrepancy_mm,
            )
            clock = temporal_offset(
                cal, frames, robot, refs, threshold_ms=thresholds.temporal_offset_ms
            )
            d, clock = _with_clock(d, robot), _with_clock(clock, robot)
            metrics += [_mark(m, rig_new) for m in (d, window, clock)]
    return EpisodeAnalysis(
        metrics=tuple(metrics),
        flagged=any(m.flagged for m in metrics),
        references_established=tuple(established),
    )
