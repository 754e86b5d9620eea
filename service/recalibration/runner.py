"""One recalibration run, executed as a persisted state machine.

    queued -> (moving -> capturing) x poses -> solving -> validating -> succeeded | failed
                                            (any state) -> failed | interrupted

Every state change is its own unit of work (with the progress: poses done of total, the
fraction, an estimate of the time left), so ``GET .../recalibrations/{run}`` follows the run and a
crash leaves a row that start-up marks ``interrupted``. The end is one unit of work: the new
version (candidate; activated when validation passes and ``auto_activate`` is on, rejected when
it fails), the run's final state, and its ``recalibration_succeeded`` / ``recalibration_failed``
alert commit together. The new version carries no tag references: the first episode analysed
against it establishes them (API.md). Any failure sends the robot ``stop`` and fails the run
with the reason; a failed or interrupted run changes no active calibration.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.alerts.episode_alerts import (
    record_recalibration_failed,
    record_recalibration_succeeded,
)
from service.calibration.model import PARENT_BASE, PARENT_EE, CameraCalibration
from service.calibration.validation import ValidationThresholds
from service.config import RigConfig
from service.errors import CalwatchError, RecalibrationFailed, RobotError
from service.recalibration.collector import FrameCollectors
from service.recalibration.solve import (
    EeTag,
    PoseViews,
    RigOutcome,
    detect_pose,
    solve_and_validate,
)
from service.robots.clock import Clock
from service.robots.protocol import RobotAdapter
from service.storage import Database, VersionRecord
from service.storage.repos.recalibrations import RunFinished, RunRecord
from service.vision.targets import CharucoSpec

log = logging.getLogger("calwatch.recalibration")


class RunTooLong(RecalibrationFailed):
    code = "max_duration_exceeded"


class NoCalibration(RecalibrationFailed):
    code = "calibration_missing"


@dataclass(frozen=True, slots=True, kw_only=True)
class RunEnv:
    """What a run needs: the database, the rig, its robot, the frame stream and a clock.

    ``clock`` runs in robot time and does every wait (a ``SimClock`` makes a simulated run
    instant). ``capture_timeout_s``: how long after the settle time a camera may take to send
    its frames. ``timer``: wall time for the compute figures.
    """

    db: Database
    rig: RigConfig
    robot: RobotAdapter
    collectors: FrameCollectors
    clock: Clock
    capture_timeout_s: float = 5.0
    thresholds: ValidationThresholds | None = None
    timer: Callable[[], float] = field(default=time.perf_counter)


def error_json(e: BaseException, *, stop_sent: bool | None) -> dict[str, Any]:
    """The run's ``error`` object: code, message, details, and whether stop got through."""
    if isinstance(e, CalwatchError):
        out: dict[str, Any] = {"code": e.code, "message": e.message, "details": dict(e.details)}
    else:
        out = {
            "code": "internal_error",
            "message": f"the run stopped on an unexpected error ({type(e).__name__}: {e})",
            "details": {},
        }
    out["stop_sent"] = stop_sent
    return out


def send_stop(robot: RobotAdapter | None) -> bool:
    """Stop the robot; False if the stop did not get through (logged)."""
    if robot is None:
        return False
    try:
        robot.stop()
        return True
    except RobotError as e:
        log.error("stop did not get through to the robot: %s", e.message)
        return False


def solvable(c: CameraCalibration) -> bool:
    return c.parent in (PARENT_BASE, PARENT_EE)


class _Run:
    def __init__(self, env: RunEnv, run: RunRecord) -> None:
        self.env = env
        self.run = run
        self.rig_id = env.rig.id
        self.cfg = env.rig.recalibration
        self.t0_s = env.clock.now()
        self.deadline_s = self.t0_s + self.cfg.max_duration_s
        self.compute_s = 0.0
        self.robot_wait_s = 0.0

    # -- persisted progress ------------------------------------------------------------------

    def _progress(self, state: str, done: int) -> None:
        now = self.env.clock.now()
        elapsed = now - self.t0_s
        total = self.run.poses_total
        eta = None
        if done > 0:
            eta = elapsed / done * (total - done) + self.compute_s / done
        with self.env.db.write() as uow:
            uow.recalibrations.advance(
                self.run.id,
                state=state,
                poses_done=done,
                detail={
                    "elapsed_s": round(elapsed, 3),
                    "eta_s": None if eta is None else round(eta, 1),
                    "compute_s": round(self.compute_s, 3),
                },
            )

    def _check_time(self, what: str) -> float:
        left = self.deadline_s - self.env.clock.now()
        if left <= 0:
            raise RunTooLong(
                f"the run exceeded recalibration.max_duration_s = {self.cfg.max_duration_s:g} s "
                f"{what}; raise it or use fewer poses",
                details={"max_duration_s": self.cfg.max_duration_s},
            )
        return left

    # -- the run -----------------------------------------------------------------------------

    def execute(self) -> RunRecord:
        env = self.env
        with env.db.read() as uow:
            active = uow.calibrations.active(self.rig_id)
        if active is None:
            raise NoCalibration(
                f"rig {self.rig_id!r} has no active calibration: a recalibration keeps the "
                "intrinsics of the active version; import one first"
            )
        wanted = [c.id for c in env.rig.cameras]
        missing = [cid for cid in wanted if active.camera(cid) is None]
        if missing:
            raise NoCalibration(
                f"the active version {active.id} has no calibration for camera "
                f"{', '.join(missing)}; import its intrinsics first",
                details={"cameras": missing},
            )
        current = [c for c in active.cameras if c.camera_id in wanted and solvable(c)]
        cam_ids = [c.camera_id for c in current]
        poses = [p.T() for p in self.cfg.poses]
        views: list[PoseViews] = []
        for i, T in enumerate(poses):
            self._check_time(f"before pose {i + 1}")
            self._progress("moving", i)
            t_wait = env.clock.now()
            state = env.robot.move(T)
            self._check_time(f"moving to pose {i + 1}")
            self._progress("capturing", i)
            not_before = state.timestamp_s + self.cfg.settle_s
            timeout = min(self.cfg.settle_s + env.capture_timeout_s, self._check_time("capturing"))
            frames = env.collectors.collect(
                self.rig_id,
                cam_ids,
                not_before_s=not_before,
                frames_per_pose=self.cfg.frames_per_pose,
                clock=env.clock,
                timeout_s=timeout,
            )
            self.robot_wait_s += env.clock.now() - t_wait
            t = env.timer()
            views.append(
                detect_pose(
                    i,
                    np.asarray(state.T_base_ee),
                    frames,
                    self._spec(),
                    ee_tag=self._ee_tag(),
                    fixed={c.camera_id: c for c in current if c.parent == PARENT_BASE},
                )
            )
            self.compute_s += env.timer() - t
        self._progress("solving", len(poses))
        t = env.timer()
        outcome = solve_and_validate(
            current,
            views,
            self._spec(),
            holdout=self.cfg.holdout,
            thresholds=env.thresholds,
            ee_tag=self._ee_tag(),
            fk_accuracy=(env.rig.robot.fk_accuracy_mm, env.rig.robot.fk_accuracy_deg),
        )
        self.compute_s += env.timer() - t
        self._progress("validating", len(poses))
        return self._finish(active, outcome)

    def _ee_tag(self) -> EeTag | None:
        t = self.env.rig.ee_tag
        if t is None:
            return None
        return EeTag(tag_id=t.id, size_m=t.size, T_ee_tag=t.T_ee_tag.T())

    def _spec(self) -> CharucoSpec:
        board = self.env.rig.board
        if board is None:
            raise RecalibrationFailed(
                f"rig {self.rig_id!r} has no board in its configuration; a recalibration "
                "needs the ChArUco board (rigs[].board)"
            )
        return board.spec()

    def _finish(self, active: VersionRecord, outcome: RigOutcome) -> RunRecord:
        env = self.env
        report = outcome.report_json()
        solved = {c.camera_id: c for c in outcome.cameras}
        cameras = [solved.get(c.camera_id, c) for c in active.cameras]
        failed = outcome.report.failed()
        detail = {
            "compute_s": round(self.compute_s, 3),
            "robot_time_s": round(env.clock.now() - self.t0_s, 3),
            "eta_s": 0.0,
        }
        with env.db.write() as uow:
            version = uow.calibrations.create(
                self.rig_id,
                cameras=cameras,
                tag_references=(),
                source="recalibration",
                validation=report,
                parent_id=active.id,
                note=f"recalibration run {self.run.id}: {self.run.reason}"[:2000],
            )
            if outcome.passed:
                if self.cfg.auto_activate:
                    uow.calibrations.activate(self.rig_id, version.id)
                run = uow.recalibrations.finish(
                    self.run.id,
                    state="succeeded",
                    validation=report,
                    result_version_id=version.id,
                    detail=detail,
                )
                worst = max(outcome.rms_px.values())
                what = "activated" if self.cfg.auto_activate else "left as a candidate"
                record_recalibration_succeeded(
                    uow,
                    rig_id=self.rig_id,
                    run_id=self.run.id,
                    detail=f"version {version.id} {what}, rms up to {worst:.2f} px",
                    now=uow.now(),
                )
                return run
            uow.calibrations.reject(self.rig_id, version.id)
            names = "; ".join(
                f"{c.name}{'' if c.camera_id is None else ' of ' + c.camera_id} "
                f"{c.value:.3g} {c.unit} (limit {c.threshold:g})"
                for c in failed
            )
            message = f"validation failed: {names}; version {version.id} rejected"
            err = {
                "code": "validation_failed",
                "message": message,
                "details": {"failed_checks": [c.to_json() for c in failed]},
                "stop_sent": None,
            }
            run = uow.recalibrations.finish(
                self.run.id,
                state="failed",
                error=err,
                validation=report,
                result_version_id=version.id,
                detail=detail,
            )
            record_recalibration_failed(
                uow, rig_id=self.rig_id, run_id=self.run.id, error=message, now=uow.now()
            )
            return run


def fail_run(
    db: Database, run: RunRecord, error: dict[str, Any], *, detail: dict[str, Any] | None = None
) -> RunRecord | None:
    """Mark ``run`` failed with ``error`` and raise its alert in one unit of work.

    None when the run had ended already (marked interrupted by a restart meanwhile).
    """
    try:
        with db.write() as uow:
            out = uow.recalibrations.finish(run.id, state="failed", error=error, detail=detail)
            record_recalibration_failed(
                uow, rig_id=run.rig_id, run_id=run.id, error=error["message"], now=uow.now()
            )
            return out
    except RunFinished:
        return None


def execute_run(env: RunEnv, run: RunRecord) -> RunRecord | None:
    """Execute a queued recalibration run to its end; never raises for a failed run.

    Returns the final record (None if another process ended the run meanwhile).
    """
    r = _Run(env, run)
    try:
        return r.execute()
    except RunFinished:
        send_stop(env.robot)
        return None
    except Exception as e:  # every failure ends the run (and stops the robot)
        stopped = send_stop(env.robot)
        if not isinstance(e, CalwatchError):
            log.exception("recalibration run %s of %s failed unexpectedly", run.id, run.rig_id)
        else:
            log.warning("recalibration run %s of %s failed: %s", run.id, run.rig_id, e.message)
        detail = {"compute_s": round(r.compute_s, 3)}
        return fail_run(env.db, run, error_json(e, stop_sent=stopped), detail=detail)
