"""Fixed-camera monitors: tag drift, the camera motion that explains it, the ee-tag projection.

A fixed camera (``parent == "base"``) sees fixed tags; through the pinned calibration each tag
lands somewhere in the base frame. If the camera was bumped, every tag appears to move with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.geometry import (
    interpolate_poses,
    invert,
    rotation_angle_rad,
    transform_points,
)
from service.monitoring.poses import average_pose, camera_pose_from_tags
from service.monitoring.types import (
    CameraCalibrationLike,
    EstablishedReference,
    FrameTags,
    Metric,
    RobotTrajectory,
    TagReferenceLike,
    frames_of,
    make_metric,
)
from service.monitoring.wrist import align_clock
from service.vision.targets import tag_corners_tag

Array = NDArray[np.float64]

PARENT_BASE = "base"


def _require_fixed(cal: CameraCalibrationLike) -> None:
    if cal.parent != PARENT_BASE:
        raise ValueError(
            f"camera {cal.camera_id} has parent {cal.parent!r}; fixed-camera monitors need "
            f"parent {PARENT_BASE!r}"
        )


def observed_tag_poses(
    cal: CameraCalibrationLike, frames: Sequence[FrameTags], *, ignore: frozenset[int] = frozenset()
) -> dict[int, tuple[Array, int]]:
    """Per tag id: its mean ``T_base_tag`` as this fixed camera sees it, and the frame count."""
    _require_fixed(cal)
    by_tag: dict[int, list[Array]] = {}
    for f in frames_of(frames, cal.camera_id):
        for d in f.detections:
            if d.tag_id not in ignore:
                by_tag.setdefault(d.tag_id, []).append(cal.T_parent_camera @ d.T_cam_tag)
    return {k: (average_pose(v), len(v)) for k, v in by_tag.items()}


def establish_camera_references(
    cal: CameraCalibrationLike,
    frames: Sequence[FrameTags],
    *,
    tag_ids: frozenset[int] | None = None,
    min_frames: int = 3,
) -> list[EstablishedReference]:
    """This fixed camera's reference for every fixed tag it saw in at least ``min_frames`` frames."""
    obs = observed_tag_poses(cal, frames)
    return [
        EstablishedReference(tag_id=k, camera_id=cal.camera_id, T_base_tag=T, n_frames=n)
        for k, (T, n) in sorted(obs.items())
        if n >= min_frames and (tag_ids is None or k in tag_ids)
    ]


def _refs_for(cal: CameraCalibrationLike, refs: Sequence[TagReferenceLike]) -> dict[int, Array]:
    return {r.tag_id: np.asarray(r.T_base_tag) for r in refs if r.camera_id == cal.camera_id}


def _frames_with(cal: CameraCalibrationLike, frames: Sequence[FrameTags], ids: set[int]) -> int:
    return sum(
        1 for f in frames_of(frames, cal.camera_id) if any(d.tag_id in ids for d in f.detections)
    )


def fixed_tag_drift(
    cal: CameraCalibrationLike,
    frames: Sequence[FrameTags],
    refs: Sequence[TagReferenceLike],
    *,
    threshold_mm: float | None,
) -> Metric:
    """``fixed_tag_drift_mm``: max over tags of |mean seen position - reference position|."""
    ref = _refs_for(cal, refs)
    obs = {k: v for k, v in observed_tag_poses(cal, frames).items() if k in ref}
    n = _frames_with(cal, frames, set(ref))
    if not obs:
        return make_metric(
            "fixed_tag_drift_mm",
            cal.camera_id,
            None,
            threshold_mm,
            0,
            {"reason": "no_reference_tags_seen", "reference_tags": sorted(ref)},
        )
    per_tag = {
        k: 1000.0 * float(np.linalg.norm(T[:3, 3] - ref[k][:3, 3])) for k, (T, _) in obs.items()
    }
    worst = max(per_tag, key=lambda k: per_tag[k])
    return make_metric(
        "fixed_tag_drift_mm",
        cal.camera_id,
        per_tag[worst],
        threshold_mm,
        n,
        {
            "per_tag_mm": {str(k): round(v, 4) for k, v in sorted(per_tag.items())},
            "worst_tag": worst,
            "tags_missing": sorted(set(ref) - set(obs)),
        },
    )


def camera_motion(
    cal: CameraCalibrationLike,
    frames: Sequence[FrameTags],
    refs: Sequence[TagReferenceLike],
    *,
    shift_threshold_mm: float | None,
    rotation_threshold_deg: float | None,
) -> tuple[Metric, Metric]:
    """``camera_shift_mm`` and ``camera_rotation_deg``: the camera motion that best explains
    the tag observations.

    Each frame's camera pose is solved from all its tags' corners at once against this camera's
    references (one PnP, :func:`~service.monitoring.poses.camera_pose_from_tags`); the robust
    mean over frames, compared with the pinned ``T_base_cam``, gives how far the camera centre
    moved and by what angle it turned. Unlike fitting the tags' 3-D positions, this uses the
    pixels directly, so the tags' poorly measured depths are not read as camera rotation.
    """
    ref = _refs_for(cal, refs)
    poses = [
        T
        for f in frames_of(frames, cal.camera_id)
        if (T := camera_pose_from_tags(f.detections, ref, cal.intrinsics)) is not None
    ]
    if not poses:
        why: dict[str, Any] = {"reason": "no_reference_tags_seen"}
        return (
            make_metric("camera_shift_mm", cal.camera_id, None, shift_threshold_mm, 0, why),
            make_metric("camera_rotation_deg", cal.camera_id, None, rotation_threshold_deg, 0, why),
        )
    n = len(poses)
    T_seen = average_pose(np.stack(poses))
    T_pinned = cal.T_parent_camera
    shift_mm = 1000.0 * float(np.linalg.norm(T_seen[:3, 3] - T_pinned[:3, 3]))
    rot_deg = float(np.degrees(rotation_angle_rad(T_pinned[:3, :3], T_seen[:3, :3])))
    seen_ids = sorted(
        {d.tag_id for f in frames_of(frames, cal.camera_id) for d in f.detections} & set(ref)
    )
    detail: dict[str, Any] = {
        "tags": seen_ids,
        "shift_base_mm": [round(1000.0 * float(x), 4) for x in T_seen[:3, 3] - T_pinned[:3, 3]],
    }
    return (
        make_metric("camera_shift_mm", cal.camera_id, shift_mm, shift_threshold_mm, n, detail),
        make_metric(
            "camera_rotation_deg", cal.camera_id, rot_deg, rotation_threshold_deg, n, detail
        ),
    )


def ee_projection(
    cal: CameraCalibrationLike,
    frames: Sequence[FrameTags],
    robot: RobotTrajectory,
    *,
    ee_tag_id: int,
    ee_tag_size_m: float,
    T_ee_tag: Array,
    threshold_px: float | None,
) -> Metric:
    """``ee_projection_px``: median over frames of the RMS distance between the ee tag's
    corners projected from FK (``inv(T_base_cam) @ T_base_ee(t) @ T_ee_tag``) and detected."""
    _require_fixed(cal)
    hits = [
        (f.timestamp_s, d)
        for f in frames_of(frames, cal.camera_id)
        for d in f.detections
        if d.tag_id == ee_tag_id
    ]
    hits = [(t, d) for t, d in hits if bool(robot.covers(t))]
    if not hits:
        return make_metric(
            "ee_projection_px", cal.camera_id, None, threshold_px, 0, {"reason": "ee_tag_not_seen"}
        )
    ts = np.array([t for t, _ in hits])
    T_base_ee = interpolate_poses(robot.times_s, robot.T_base_ee, ts)  # (M, 4, 4)
    T_cam_base = invert(cal.T_parent_camera)
    corners_tag = tag_corners_tag(ee_tag_size_m)
    errs = []
    for (_, d), T_be in zip(hits, T_base_ee, strict=True):
        px = cal.intrinsics.project(transform_points(T_cam_base @ T_be @ T_ee_tag, corners_tag))
        errs.append(float(np.sqrt(np.mean(np.sum((px - d.corners_px) ** 2, axis=1)))))
    e = np.asarray(errs)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return make_metric(
            "ee_projection_px",
            cal.camera_id,
            None,
            threshold_px,
            0,
            {"reason": "ee_tag_behind_camera"},
        )
    return make_metric(
        "ee_projection_px",
        cal.camera_id,
        float(np.median(e)),
        threshold_px,
        int(e.size),
        {"p95_px": round(float(np.percentile(e, 95)), 4)},
    )


def ee_tag_temporal_offset(
    cal: CameraCalibrationLike,
    frames: Sequence[FrameTags],
    robot: RobotTrajectory,
    *,
    ee_tag_id: int,
    T_ee_tag: Array,
    threshold_ms: float | None,
    search_s: float = 0.1,
    min_speed_m_s: float = 0.03,
    min_frames: int = 8,
) -> Metric:
    """``temporal_offset_ms`` of a fixed camera that sees the ee tag: the tag's centre through
    this calibration (``T_base_cam @ T_cam_tag``) against FK (``T_base_ee(t) @ T_ee_tag``)."""
    _require_fixed(cal)
    seen = [
        (f.timestamp_s, (cal.T_parent_camera @ d.T_cam_tag)[:3, 3])
        for f in frames_of(frames, cal.camera_id)
        for d in f.detections
        if d.tag_id == ee_tag_id
    ]
    ts = np.array([t for t, _ in seen], dtype=np.float64)
    p = np.array([q for _, q in seen], dtype=np.float64).reshape(-1, 3)
    track = (robot.T_base_ee @ np.asarray(T_ee_tag))[:, :3, 3]  # (N, 3) tag centre by FK
    return align_clock(
        cal.camera_id,
        ts,
        p,
        robot.times_s,
        track,
        threshold_ms=threshold_ms,
        search_s=search_s,
        min_speed_m_s=min_speed_m_s,
        min_frames=min_frames,
        gaps_s=robot.gaps_s,
    )
