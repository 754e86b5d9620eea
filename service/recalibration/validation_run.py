"""A validation-only run: the active calibration checked on the live rig, nothing solved.

Three checks, in one go (about two minutes of robot time on the example rig):

- cross-camera consistency: at each of the positions, the board's pose in the base frame as
  each camera sees it through the active calibration (a wrist camera through the robot's pose);
  every pair of cameras must agree (median over the positions) within ``consistency_mm`` /
  ``consistency_deg``;
- the robot projection test over ``POSITIONS`` (20) positions: the end-effector tag's corners
  projected through FK, ``T_ee_tag`` and a fixed camera's calibration against where the camera
  saw them; for a wrist camera, the (still) board's corners projected through FK and the
  hand-eye transform from the board pose it sees on median over the positions. Mean error per
  camera below ``projection_mean_px``;
- temporal alignment of a fast distinctive motion: the camera's track (the wrist camera's
  position from the board, a fixed camera's view of the ee tag) against the encoder's, and the
  time shift that best aligns them (``monitoring.wrist.align_clock``) within
  ``temporal_offset_ms``. The report keeps both tracks (position against time) for the plot.

The report is stored on the active version (``validation_reports``; versions stay immutable)
and a failure raises ``recalibration_failed`` naming the camera and the check.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.alerts.episode_alerts import record_recalibration_failed
from service.calibration.model import PARENT_BASE, PARENT_EE, CameraCalibration
from service.calibration.validation import Check, check
from service.errors import CalwatchError
from service.geometry import invert, rotation_angle_rad
from service.monitoring.wrist import align_clock
from service.recalibration.runner import (
    NoCalibration,
    RunEnv,
    RunTooLong,
    error_json,
    fail_run,
    send_stop,
)
from service.recalibration.solve import (
    EeTag,
    PoseViews,
    _scaled,
    detect_pose,
    ee_tag_errors_px,
)
from service.robots.motion import interpolate_T
from service.storage import VersionRecord
from service.storage.repos.recalibrations import RunFinished, RunRecord
from service.vision.apriltag import detect_tags
from service.vision.charuco import board_pose, detect_charuco, drop_reason
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]
Track = Callable[[float, float], tuple[Array, Array]]  # (t0, t1) -> times (N,), T_base_ee (N,4,4)

log = logging.getLogger("calwatch.recalibration")

POSITIONS = 20
#: The fast motion: legs of this length (m) along the base's y and x axes, at full speed.
FAST_LEG_M = 0.12


@dataclass(frozen=True, slots=True, kw_only=True)
class LiveThresholds:
    """Pass/fail limits of the live validation (tighter than a solve's acceptance: the
    calibration under test was already accepted once)."""

    consistency_mm: float = 2.0
    consistency_deg: float = 1.0
    projection_mean_px: float = 2.0
    temporal_offset_ms: float = 5.0


def positions(poses: Sequence[Array], n: int = POSITIONS) -> list[Array]:
    """``n`` positions: the recalibration poses, then midpoints between neighbours as needed."""
    out = [np.asarray(T, dtype=np.float64) for T in poses]
    k = 0
    while len(out) < n and len(poses) >= 2:
        a, b = poses[k % len(poses)], poses[(k + 1) % len(poses)]
        out.append(interpolate_T(a, b, 0.5 + 0.1 * (k // len(poses))))
        k += 1
    return out[:n]


def _board_in_base(
    cal: CameraCalibration, model: Any, det: Any, spec: CharucoSpec, T_base_ee: Array
) -> Array | None:
    try:
        T_cb = board_pose(det, spec, model).T_camera_board
    except ValueError:
        return None
    T_base_parent = T_base_ee if cal.parent == PARENT_EE else np.eye(4)
    return T_base_parent @ cal.T_parent_camera @ T_cb


class _Validation:
    def __init__(self, env: RunEnv, run: RunRecord, track: Track | None, th: LiveThresholds):
        self.env = env
        self.run = run
        self.rig_id = env.rig.id
        self.track = track
        self.th = th
        self.t0_s = env.clock.now()
        self.compute_s = 0.0

    def _progress(self, state: str, done: int, total: int) -> None:
        with self.env.db.write() as uow:
            uow.recalibrations.advance(
                self.run.id,
                state=state,
                poses_done=done,
                detail={"elapsed_s": round(self.env.clock.now() - self.t0_s, 3), "total": total},
            )

    def _robot_track(self, t0: float, t1: float) -> tuple[Array, Array]:
        if self.track is not None:
            return self.track(t0, t1)
        with self.env.db.read() as uow:
            return uow.robot_states.between(self.rig_id, t0, t1)

    def execute(self) -> RunRecord:
        env, cfg = self.env, self.env.rig.recalibration
        board = env.rig.board
        if board is None:
            raise NoCalibration(f"rig {self.rig_id!r} has no board configured (rigs[].board)")
        spec = board.spec()
        with env.db.read() as uow:
            active = uow.calibrations.active(self.rig_id)
        if active is None:
            raise NoCalibration(f"rig {self.rig_id!r} has no active calibration to validate")
        wanted = [c.id for c in env.rig.cameras]
        cams = [c for c in active.cameras if c.camera_id in wanted]
        missing = sorted(set(wanted) - {c.camera_id for c in cams})
        if missing:
            raise NoCalibration(
                f"the active version {active.id} has no calibration for camera "
                f"{', '.join(missing)}",
                details={"cameras": missing},
            )
        cam_ids = [c.camera_id for c in cams]
        tag = None
        if env.rig.ee_tag is not None:
            et = env.rig.ee_tag
            tag = EeTag(tag_id=et.id, size_m=et.size, T_ee_tag=et.T_ee_tag.T())
        fixed = {c.camera_id: c for c in cams if c.parent == PARENT_BASE}
        where = positions([p.T() for p in cfg.poses])
        total = len(where) + 1
        views: list[PoseViews] = []
        deadline_s = self.t0_s + cfg.max_duration_s
        for i, T in enumerate(where):
            if env.clock.now() > deadline_s:
                raise RunTooLong(
                    f"the validation run exceeded recalibration.max_duration_s = "
                    f"{cfg.max_duration_s:g} s at position {i + 1}",
                    details={"max_duration_s": cfg.max_duration_s},
                )
            self._progress("moving", i, total)
            state = env.robot.move(T)
            self._progress("capturing", i, total)
            frames = env.collectors.collect(
                self.rig_id,
                cam_ids,
                not_before_s=state.timestamp_s + cfg.settle_s,
                frames_per_pose=cfg.frames_per_pose,
                clock=env.clock,
                timeout_s=cfg.settle_s + env.capture_timeout_s,
            )
            t = env.timer()
            views.append(
                detect_pose(i, np.asarray(state.T_base_ee), frames, spec, ee_tag=tag, fixed=fixed)
            )
            self.compute_s += env.timer() - t
        self._progress("moving", len(where), total)

        # The fast motion starts where the most cameras see a target that moves with the robot
        # (the board for a wrist camera, the ee tag for a fixed one); only those are tracked.
        def moving_targets(p: PoseViews) -> list[str]:
            return [
                cid
                for cid in cam_ids
                if (cid in fixed and cid in p.ee_tag_px) or (cid not in fixed and cid in p.views)
            ]

        best = max(views, key=lambda p: len(moving_targets(p)))
        fast = self._fast_motion(where[best.index], moving_targets(best))
        self._progress("validating", total, total)
        t = env.timer()
        report = self._report(cams, views, fast, spec, tag)
        self.compute_s += env.timer() - t
        return self._finish(active, report)

    def _fast_motion(
        self, T0: Array, cam_ids: list[str]
    ) -> tuple[dict[str, list[tuple[float, Any]]], float, float]:
        """Frames during out-and-back legs at full speed, and the time span of the motion."""
        env = self.env
        start = env.robot.move(T0)
        t_start = start.timestamp_s
        if not cam_ids:
            return {}, t_start, t_start
        window = env.collectors.open(
            self.rig_id, cam_ids, not_before_s=t_start, frames_per_pose=None, until_s=math.inf
        )
        try:
            for d in ([0, FAST_LEG_M, 0], [0, -FAST_LEG_M, 0], [FAST_LEG_M, 0, 0], [0, 0, 0]):
                T = T0.copy()
                T[:3, 3] += d
                env.robot.move(T)
            t_end = env.clock.now()
            env.clock.sleep(0.3)  # the last frames of the motion are still on their way
        finally:
            frames = env.collectors.close(window)
        return (
            {c: [(f.timestamp_s, f.image_gray) for f in fs if f.timestamp_s <= t_end]
             for c, fs in frames.items()},
            t_start,
            t_end,
        )  # fmt: skip

    def _report(
        self,
        cams: list[CameraCalibration],
        views: list[PoseViews],
        fast: tuple[dict[str, list[tuple[float, Any]]], float, float],
        spec: CharucoSpec,
        tag: EeTag | None,
    ) -> dict[str, Any]:
        th = self.th
        checks: list[Check] = []
        sizes: dict[str, tuple[int, int]] = {}
        for p in views:
            for cid, det in p.views.items():
                sizes.setdefault(cid, det.image_size)
        by_id = {c.camera_id: c for c in cams}
        models = {
            c.camera_id: _scaled(
                c.intrinsics, sizes.get(c.camera_id, (c.intrinsics.width, c.intrinsics.height))
            )
            for c in cams
        }
        Ts = [p.T_base_ee for p in views]
        # 1. cross-camera consistency: the board in base per camera and position
        boards: dict[str, dict[int, Array]] = {c.camera_id: {} for c in cams}
        for p in views:
            for cid, det in p.views.items():
                B = _board_in_base(by_id[cid], models[cid], det, spec, p.T_base_ee)
                if B is not None:
                    boards[cid][p.index] = B
        for a, b in combinations(sorted(c for c in boards if boards[c]), 2):
            common = sorted(set(boards[a]) & set(boards[b]))
            if not common:
                continue
            dt = [np.linalg.norm(boards[a][i][:3, 3] - boards[b][i][:3, 3]) * 1e3 for i in common]
            dr = [
                np.degrees(rotation_angle_rad(boards[a][i][:3, :3], boards[b][i][:3, :3]))
                for i in common
            ]
            pair = f"{a}/{b}"
            checks.append(
                check(
                    "consistency_translation", pair, float(np.median(dt)), th.consistency_mm, "mm"
                )
            )
            checks.append(
                check("consistency_rotation", pair, float(np.median(dr)), th.consistency_deg, "deg")
            )
        # 2. robot projection
        projection: dict[str, dict[str, Any]] = {}
        for c in cams:
            cid = c.camera_id
            errs: Array | None = None
            if c.parent == PARENT_BASE and tag is not None:
                seen = [(p.index, p.ee_tag_px[cid]) for p in views if cid in p.ee_tag_px]
                if seen:
                    errs = ee_tag_errors_px(models[cid], c.T_parent_camera, Ts, tag, seen)
                    projection[cid] = {"target": "ee_tag", "positions": len(seen)}
            elif c.parent == PARENT_EE and boards[cid]:
                # the board stands still: its pose through FK and the hand-eye transform must
                # not depend on where the robot is (the median over the positions is the
                # reference; a constant offset is the cross-camera check's to find)
                own = list(boards[cid].values())
                T_base_board = own[0].copy()
                T_base_board[:3, 3] = np.median(np.stack([B[:3, 3] for B in own]), axis=0)
                e: list[Array] = []
                n = 0
                for p in views:
                    view = p.views.get(cid)
                    if view is None:
                        continue
                    n += 1
                    T_cb = invert(p.T_base_ee @ c.T_parent_camera) @ T_base_board
                    obj = view.object_points(spec)
                    px = models[cid].project(obj @ T_cb[:3, :3].T + T_cb[:3, 3])
                    e.append(np.linalg.norm(px - view.corners_px, axis=1))
                if e:
                    errs = np.concatenate(e)
                    projection[cid] = {"target": "board", "positions": n}
            if errs is not None:
                projection[cid].update({"mean_px": float(errs.mean()), "max_px": float(errs.max())})
                checks.append(
                    check(
                        "robot_projection_mean",
                        cid,
                        float(errs.mean()),
                        th.projection_mean_px,
                        "px",
                    )
                )
        # 3. temporal alignment of the fast motion
        frames, t_start, t_end = fast
        track_t, track_T = self._robot_track(t_start - 0.5, t_end + 0.5)
        temporal: dict[str, Any] = {}
        for c in cams:
            cid = c.camera_id
            seen_t: list[float] = []
            seen_p: list[Array] = []
            X = c.T_parent_camera
            if c.parent == PARENT_EE and cid in boards and boards[cid]:
                ref = np.median(np.stack([B[:3, 3] for B in boards[cid].values()]), axis=0)
                R_ref = next(iter(boards[cid].values()))[:3, :3]
                T_ref = np.eye(4)
                T_ref[:3, :3], T_ref[:3, 3] = R_ref, ref
                for ts, img in frames.get(cid, []):
                    det = detect_charuco(img, spec)
                    if drop_reason(det, spec, 0.25) is not None:
                        continue
                    try:
                        T_cb = board_pose(det, spec, models[cid]).T_camera_board
                    except ValueError:
                        continue
                    seen_t.append(ts)
                    seen_p.append((T_ref @ invert(T_cb))[:3, 3])
                track_p = (track_T @ X)[:, :3, 3] if track_t.size else np.zeros((0, 3))
            elif c.parent == PARENT_BASE and tag is not None:
                for ts, img in frames.get(cid, []):
                    for d in detect_tags(img, models[cid], size_m={tag.tag_id: tag.size_m}):
                        seen_t.append(ts)
                        seen_p.append((X @ d.T_cam_tag)[:3, 3])
                track_p = (track_T @ tag.T_ee_tag)[:, :3, 3] if track_t.size else np.zeros((0, 3))
            else:
                continue
            m = align_clock(
                cid,
                np.asarray(seen_t),
                np.asarray(seen_p).reshape(-1, 3),
                track_t,
                track_p,
                threshold_ms=th.temporal_offset_ms,
            )
            temporal[cid] = {
                "offset_ms": m.value,
                "n_frames": m.n_samples,
                "detail": dict(m.detail),
                "plot": {
                    "camera_t_s": [round(x - t_start, 4) for x in seen_t],
                    "camera_xyz_m": np.asarray(seen_p).reshape(-1, 3).round(5).tolist(),
                    "encoder_t_s": (track_t - t_start).round(4).tolist(),
                    "encoder_xyz_m": np.asarray(track_p).round(5).tolist(),
                },
            }
            if m.value is not None:
                checks.append(
                    check("temporal_offset", cid, abs(m.value), th.temporal_offset_ms, "ms")
                )
        passed = bool(checks) and all(c.passed for c in checks)
        return {
            "passed": passed,
            "checks": [c.to_json() for c in checks],
            "positions": len(views),
            "projection": projection,
            "temporal": temporal,
            "robot_time_s": round(self.env.clock.now() - self.t0_s, 3),
        }

    def _finish(self, active: VersionRecord, report: dict[str, Any]) -> RunRecord:
        failed = [c for c in report["checks"] if not c["passed"]]
        detail = {
            "compute_s": round(self.compute_s, 3),
            "robot_time_s": report["robot_time_s"],
            "validated_version": active.id,
        }
        with self.env.db.write() as uow:
            uow.recalibrations.add_report(self.rig_id, active.id, run_id=self.run.id, report=report)
            if report["passed"]:
                return uow.recalibrations.finish(
                    self.run.id,
                    state="succeeded",
                    validation=report,
                    result_version_id=active.id,
                    detail=detail,
                )
            what = (
                "; ".join(
                    f"{c['name']} of {c['camera_id']} {c['value']:.3g} {c['unit']} "
                    f"(limit {c['threshold']:g})"
                    for c in failed
                )
                or "no check could be measured"
            )
            message = f"validation of version {active.id} failed: {what}"
            run = uow.recalibrations.finish(
                self.run.id,
                state="failed",
                validation=report,
                result_version_id=active.id,
                error={
                    "code": "validation_failed",
                    "message": message,
                    "details": {"failed_checks": failed},
                    "stop_sent": None,
                },
                detail=detail,
            )
            record_recalibration_failed(
                uow, rig_id=self.rig_id, run_id=self.run.id, error=message, now=uow.now()
            )
            return run


def make_validator(
    track: Track | None = None, thresholds: LiveThresholds | None = None
) -> Callable[[RunEnv, RunRecord], RunRecord | None]:
    """The ``validator`` a ``Recalibrations`` runs validation runs with.

    ``track``: the robot's recorded poses between two times (default: the robot states the
    capture workers posted, from the database).
    """
    th = thresholds or LiveThresholds()

    def validate(env: RunEnv, run: RunRecord) -> RunRecord | None:
        v = _Validation(env, run, track, th)
        try:
            return v.execute()
        except RunFinished:
            send_stop(env.robot)
            return None
        except Exception as e:  # every failure ends the run (and stops the robot)
            stopped = send_stop(env.robot)
            if not isinstance(e, CalwatchError):
                log.exception("validation run %s failed unexpectedly", run.id)
            return fail_run(env.db, run, error_json(e, stop_sent=stopped))

    return validate


__all__ = ["POSITIONS", "LiveThresholds", "make_validator", "positions"]
