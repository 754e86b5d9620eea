"""Wrist-camera monitors: hand-eye discrepancy, its window over episodes, the clock offset.

A wrist camera (``parent == "ee"``) sees the fixed tags, whose rig-wide positions are known, so
each frame gives the camera's pose in the base frame twice: from the tags, and from the robot's
FK times the hand-eye calibration. Their distance is the discrepancy; the timestamp shift that
makes the two trajectories agree best is the clock offset.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from service.geometry import interpolate_poses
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

Array = NDArray[np.float64]

PARENT_EE = "ee"


def _rig_refs(refs: Sequence[TagReferenceLike]) -> dict[int, Array]:
    return {r.tag_id: np.asarray(r.T_base_tag) for r in refs if r.camera_id is None}


def establish_rig_references(
    cals: Sequence[CameraCalibrationLike],
    frames: Sequence[FrameTags],
    robot: RobotTrajectory | None,
    *,
    tag_ids: frozenset[int],
    min_frames: int = 3,
) -> list[EstablishedReference]:
    """Rig-wide tag references (``camera_id`` None) from every camera that saw the tags.

    A fixed camera contributes ``T_base_cam @ T_cam_tag``; a wrist camera
    ``T_base_ee(t) @ T_ee_cam @ T_cam_tag`` with FK interpolated at the frame's time (only
    while the robot's states cover it). Each tag's pose is the robust mean of all of them.
    """
    by_tag: dict[int, list[Array]] = {}
    for cal in cals:
        fs = frames_of(frames, cal.camera_id)
        if cal.parent == "base":
            for f in fs:
                for d in f.detections:
                    if d.tag_id in tag_ids:
                        by_tag.setdefault(d.tag_id, []).append(cal.T_parent_camera @ d.T_cam_tag)
        elif cal.parent == PARENT_EE and robot is not None and robot.times_s.size:
            fs = [f for f in fs if bool(robot.covers(f.timestamp_s)) and f.detections]
            if not fs:
                continue
            T_be = interpolate_poses(robot.times_s, robot.T_base_ee, [f.timestamp_s for f in fs])
            for f, T in zip(fs, T_be, strict=True):
                for d in f.detections:
                    if d.tag_id in tag_ids:
                        by_tag.setdefault(d.tag_id, []).append(
                            T @ cal.T_parent_camera @ d.T_cam_tag
                        )
    return [
        EstablishedReference(tag_id=k, camera_id=None, T_base_tag=average_pose(v), n_frames=len(v))
        for k, v in sorted(by_tag.items())
        if len(v) >= min_frames
    ]


def _require_wrist(cal: CameraCalibrationLike) -> None:
    if cal.parent != PARENT_EE:
        raise ValueError(
            f"camera {cal.camera_id} has parent {cal.parent!r}; wrist monitors need parent "
            f"{PARENT_EE!r}"
        )


def camera_positions_from_tags(
    cal: CameraCalibrationLike, frames: Sequence[FrameTags], refs: Sequence[TagReferenceLike]
) -> tuple[Array, Array]:
    """``(times_s (M,), p_base_cam (M, 3))`` for the frames that saw a rig-wide reference tag."""
    rig = _rig_refs(refs)
    ts, ps = [], []
    for f in frames_of(frames, cal.camera_id):
        T = camera_pose_from_tags(f.detections, rig, cal.intrinsics)
        if T is not None:
            ts.append(f.timestamp_s)
            ps.append(T[:3, 3])
    return np.asarray(ts, dtype=np.float64), np.asarray(ps, dtype=np.float64).reshape(-1, 3)


def _fk_positions(cal: CameraCalibrationLike, robot: RobotTrajectory, times_s: Array) -> Array:
    T_be = interpolate_poses(robot.times_s, robot.T_base_ee, times_s)  # (M, 4, 4)
    return np.asarray((T_be @ cal.T_parent_camera)[:, :3, 3], dtype=np.float64)


def wrist_discrepancy(
    cal: CameraCalibrationLike,
    frames: Sequence[FrameTags],
    robot: RobotTrajectory,
    refs: Sequence[TagReferenceLike],
    *,
    threshold_mm: float | None,
) -> Metric:
    """``wrist_discrepancy_mm``: median over frames of |camera position from the tags - from FK|."""
    _require_wrist(cal)
    ts, p_tags = camera_positions_from_tags(cal, frames, refs)
    inside = robot.covers(ts)
    ts, p_tags = ts[inside], p_tags[inside]
    if ts.size == 0:
        return make_metric(
            "wrist_discrepancy_mm",
            cal.camera_id,
            None,
            threshold_mm,
            0,
            {"reason": "no_reference_tags_seen_while_robot_states_cover"},
        )
    d_mm = 1000.0 * np.linalg.norm(p_tags - _fk_positions(cal, robot, ts), axis=1)
    return make_metric(
        "wrist_discrepancy_mm",
        cal.camera_id,
        float(np.median(d_mm)),
        threshold_mm,
        int(ts.size),
        {
            "p95_mm": round(float(np.percentile(d_mm, 95)), 4),
            "mean_offset_base_mm": [
                round(1000.0 * float(x), 4)
                for x in np.mean(p_tags - _fk_positions(cal, robot, ts), axis=0)
            ],
        },
    )


def wrist_discrepancy_window(
    camera_id: str,
    values_mm: Sequence[float | None],
    *,
    window: int,
    threshold_mm: float | None,
) -> Metric:
    """``wrist_discrepancy_window_mm``: mean of the last ``window`` measured episode values.

    ``values_mm``: this camera's ``wrist_discrepancy_mm`` of the episodes pinned to the current
    version, oldest first, ending with the episode being analysed (None entries, episodes that
    could not be measured, are skipped). A new version starts an empty list.
    """
    if window < 1:
        raise ValueError("window must be at least 1 episode")
    vals = [float(v) for v in values_mm if v is not None][-window:]
    if not vals:
        return make_metric(
            "wrist_discrepancy_window_mm",
            camera_id,
            None,
            threshold_mm,
            0,
            {"reason": "no_measured_episodes", "window": window},
        )
    return make_metric(
        "wrist_discrepancy_window_mm",
        camera_id,
        float(np.mean(vals)),
        threshold_mm,
        len(vals),
        {"window": window, "episodes": len(vals)},
    )


def _interp_track(track_t: Array, track_p: Array, query_s: Array) -> Array:
    """(M, 3) positions of a (N, 3) track sampled at ``track_t`` (N,), linear per axis."""
    return np.stack([np.interp(query_s, track_t, track_p[:, k]) for k in range(3)], axis=1)


def align_clock(
    camera_id: str,
    times_s: Array,
    p_seen: Array,
    track_t: Array,
    track_p: Array,
    *,
    threshold_ms: float | None,
    search_s: float = 0.1,
    grid_step_s: float = 0.002,
    min_speed_m_s: float = 0.03,
    min_frames: int = 8,
    gaps_s: Sequence[tuple[float, float]] = (),
) -> Metric:
    """``temporal_offset_ms``: the shift ``dt`` (robot_time = frame_timestamp + dt) that best
    aligns positions seen at frame times ``times_s`` (M,) / ``p_seen`` (M, 3) with the same
    point's robot track ``track_p`` (N, 3) at robot times ``track_t`` (N,).

    The cost of a shift is the spread of the residuals (seen - track(t + dt)) about their mean,
    Huber-weighted past 3 mm, so a constant calibration error does not pull the estimate and a
    rare wrong tag pose does not drag it. A grid over ``+-search_s`` finds the basin; a bounded
    1-D minimisation within one grid step around it refines it. Unobservable (None,
    ``detail.reason = "unobservable"``) when the track's median speed at the frames is under
    ``min_speed_m_s`` or fewer than ``min_frames`` frames stay inside the track for every shift.
    ``gaps_s``: open intervals of robot time where the track is unknown (see
    ``RobotTrajectory.gaps_s``); a frame whose shifts reach into one is not used.
    """
    ts = np.asarray(times_s, dtype=np.float64).reshape(-1)
    p = np.asarray(p_seen, dtype=np.float64).reshape(-1, 3)
    kind = "temporal_offset_ms"
    if track_t.size < 2:
        why: dict[str, Any] = {"reason": "unobservable", "why": "fewer than two robot states"}
        return make_metric(kind, camera_id, None, threshold_ms, 0, why)
    inside = (ts - search_s >= track_t[0]) & (ts + search_s <= track_t[-1])
    for a, b in gaps_s:
        inside &= (ts + search_s <= a) | (ts - search_s >= b)
    ts, p = ts[inside], p[inside]
    if ts.size < min_frames:
        why = {"reason": "unobservable", "why": f"{ts.size} usable frames, need {min_frames}"}
        return make_metric(kind, camera_id, None, threshold_ms, int(ts.size), why)
    h = 0.005
    v = (_interp_track(track_t, track_p, ts + h) - _interp_track(track_t, track_p, ts - h)) / (
        2 * h
    )
    speed = float(np.median(np.linalg.norm(v, axis=1)))
    if speed < min_speed_m_s:
        why = {
            "reason": "unobservable",
            "median_speed_m_s": round(speed, 5),
            "min_speed_m_s": min_speed_m_s,
        }
        return make_metric(kind, camera_id, None, threshold_ms, int(ts.size), why)

    def cost(dt: float) -> float:
        r = p - _interp_track(track_t, track_p, ts + dt)  # (M, 3)
        r = r - np.mean(r, axis=0)
        a = np.sqrt(np.sum(r**2, axis=1))
        c = 0.003
        return float(np.sum(np.where(a < c, 0.5 * a**2, c * (a - 0.5 * c))))

    grid = np.arange(-search_s, search_s + 0.5 * grid_step_s, grid_step_s)
    costs = np.array([cost(float(g)) for g in grid])
    i = int(np.argmin(costs))
    lo = float(grid[max(i - 1, 0)])
    hi = float(grid[min(i + 1, grid.size - 1)])
    res = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
    detail = {
        "median_speed_m_s": round(speed, 5),
        "search_ms": 1000.0 * search_s,
        "at_search_edge": i in (0, grid.size - 1),
    }
    return make_metric(kind, camera_id, 1000.0 * float(res.x), threshold_ms, int(ts.size), detail)


def temporal_offset(
    cal: CameraCalibrationLike,
    frames: Sequence[FrameTags],
    robot: RobotTrajectory,
    refs: Sequence[TagReferenceLike],
    *,
    threshold_ms: float | None,
    search_s: float = 0.1,
    grid_step_s: float = 0.002,
    min_speed_m_s: float = 0.03,
    min_frames: int = 8,
) -> Metric:
    """``temporal_offset_ms`` of a wrist camera: its positions from the fixed tags against
    FK x hand-eye (see :func:`align_clock`)."""
    _require_wrist(cal)
    ts, p_tags = camera_positions_from_tags(cal, frames, refs)
    track = (robot.T_base_ee @ cal.T_parent_camera)[:, :3, 3]  # (N, 3) camera centre by FK
    return align_clock(
        cal.camera_id,
        ts,
        p_tags,
        robot.times_s,
        track,
        threshold_ms=threshold_ms,
        search_s=search_s,
        grid_step_s=grid_step_s,
        min_speed_m_s=min_speed_m_s,
        min_frames=min_frames,
        gaps_s=robot.gaps_s,
    )
