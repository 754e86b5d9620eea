"""Starting runs: manual, on drift (once per firing alert), on a schedule; recovery at start-up.

:class:`Recalibrations` is what the API, the CLI and the daemon's scheduler talk to. ``start``
writes the queued run (409 ``recalibration_running`` while the rig has an unfinished run, held
by the database) and hands its execution to ``spawn`` (a daemon thread by default; tests run it
inline). ``recover`` marks the runs a crash left mid-way ``interrupted`` and sends their robots
``stop``. ``check_drift`` starts one run per firing drift alert of a rig with
``auto_on_drift`` (the run records the alert's id, so the same alert never starts a second
one). ``install`` puts the drift check (an interval job) and each rig's ``schedule_cron`` (a
cron job) on the daemon's scheduler.

Safe robot: a rig that requires an arm (``recalibration.require_armed``, or by default an
``http`` robot, see :func:`service.config.models.requires_arm`) starts an automatic run (drift or
schedule) only while an operator armed it (:meth:`arm`, ``POST .../recalibrations/arm``) and no
episode records. Otherwise the run is stored ``waiting_for_arm`` (the robot is not touched) and
:meth:`release_waiting`, called on every poll and on each arm, starts it once the rig is armed
and idle. A manual run never waits: it replaces an automatic run that waits (that run ends
``interrupted``, code ``superseded``), and is 409 only while a run actually executes.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from service.alerts.episode_alerts import record_recalibration_failed
from service.alerts.rules import DRIFT_KINDS
from service.config import RigConfig, Settings
from service.config.models import requires_arm
from service.errors import (
    BadInput,
    InsufficientStorage,
    NotFound,
    RunInProgress,
    Unavailable,
)
from service.recalibration.collector import FrameCollectors
from service.recalibration.runner import RunEnv, execute_run, send_stop
from service.recalibration.validation_run import make_validator, positions
from service.robots.clock import Clock, WallClock
from service.robots.factory import make_robot
from service.robots.protocol import RobotAdapter
from service.storage import Database
from service.storage.repos.recalibrations import ArmRecord, RunFinished, RunKind, RunRecord
from service.storage.uow import UnitOfWork

log = logging.getLogger("calwatch.recalibration")

Spawn = Callable[[Callable[[], None]], None]
#: How often the daemon looks for drift alerts and due schedules (s).
POLL_S = 15.0
#: A crashed run is ended ``interrupted`` once the database answers, tried for this long (s).
CRASH_END_WITHIN_S = 600.0
CRASH_RETRY_S = 1.0


def thread_spawn(work: Callable[[], None]) -> None:
    threading.Thread(target=work, name="calwatch-recalibration", daemon=True).start()


class Recalibrations:
    """The runs of every configured rig."""

    def __init__(
        self,
        *,
        db: Database,
        settings: Settings,
        collectors: FrameCollectors,
        robots: Mapping[str, RobotAdapter | None],
        clock: Clock | None = None,
        spawn: Spawn = thread_spawn,
        capture_timeout_s: float = 5.0,
        validator: Callable[[RunEnv, RunRecord], RunRecord | None] | None = None,
    ) -> None:
        self.db = db
        self.settings = settings
        self.collectors = collectors
        self.robots = dict(robots)
        self.clock: Clock = clock if clock is not None else WallClock()
        self.spawn = spawn
        self.capture_timeout_s = capture_timeout_s
        self.validator = validator if validator is not None else make_validator()

    @classmethod
    def from_settings(
        cls, settings: Settings, db: Database, collectors: FrameCollectors, **kw: Any
    ) -> Recalibrations:
        """The daemon's: a robot adapter per rig from its ``robot`` settings, wall clock."""
        robots = {
            r.id: make_robot(r.robot.model_dump(exclude_none=True), key=f"rigs[{i}].robot")
            for i, r in enumerate(settings.rigs)
        }
        return cls(db=db, settings=settings, collectors=collectors, robots=robots, **kw)

    # -- starting ---------------------------------------------------------------------------

    def rig(self, rig_id: str) -> RigConfig:
        rig = self.settings.rig(rig_id)
        if rig is None:
            raise NotFound(
                f"no configured rig {rig_id!r}; GET /v1/rigs lists them", details={"rig_id": rig_id}
            )
        return rig

    def env(self, rig_id: str) -> RunEnv:
        rig = self.rig(rig_id)
        robot = self.robots.get(rig_id)
        if robot is None:
            raise BadInput(
                f"rig {rig_id!r} has no robot (robot.adapter: {rig.robot.adapter}); a run "
                "needs one to move the board views",
                details={"rig_id": rig_id},
            )
        return RunEnv(
            db=self.db,
            rig=rig,
            robot=robot,
            collectors=self.collectors,
            clock=self.clock,
            capture_timeout_s=self.capture_timeout_s,
        )

    def start(
        self,
        rig_id: str,
        *,
        reason: str = "",
        trigger: str = "manual",
        kind: RunKind = "recalibration",
        alert_id: str | None = None,
    ) -> RunRecord:
        """Queue a run and start executing it; ``RunInProgress`` while one runs.

        An automatic run (``trigger`` drift or schedule) of a rig that requires an arm is
        stored ``waiting_for_arm`` instead, unless the rig is armed and no episode records.
        """
        env = self.env(rig_id)
        if kind == "recalibration":
            total = len(env.rig.recalibration.poses)
            if total < 3:
                raise BadInput(
                    f"rig {rig_id!r} has {total} recalibration poses; configure at least 3 "
                    "(rigs[].recalibration.poses)",
                    details={"rig_id": rig_id, "poses": total},
                )
        else:  # the projection positions, then the fast motion
            total = len(positions([p.T() for p in env.rig.recalibration.poses])) + 1
        automatic = trigger != "manual"
        with self.db.write() as uow:
            hold = automatic and self.held_by(uow, env.rig) is not None
            if not automatic:
                self._supersede_waiting(uow, rig_id, kind)
            run = uow.recalibrations.create(
                rig_id, reason=reason, trigger=trigger, poses_total=total, kind=kind,
                alert_id=alert_id, waiting=hold,
            )  # fmt: skip
        if hold:
            log.warning(
                "%s run %s of %s waits for an operator to arm the rig (%s: %s)",
                kind, run.id, rig_id, trigger, reason,
            )  # fmt: skip
            return run
        log.info("%s run %s of %s queued (%s: %s)", kind, run.id, rig_id, trigger, reason)
        self.spawn(lambda: self._execute(env, run))
        return run

    # -- arming -------------------------------------------------------------------------------

    def requires_arm(self, rig_id: str) -> bool:
        rig = self.rig(rig_id)
        return requires_arm(rig.recalibration, rig.robot)

    def held_by(self, uow: UnitOfWork, rig: RigConfig) -> str | None:
        """Why an automatic run of ``rig`` may not start now (None: it may)."""
        if not requires_arm(rig.recalibration, rig.robot):
            return None
        arm = uow.recalibrations.arm_state(rig.id)
        if not arm.armed:
            return "not_armed"
        if uow.recalibrations.recording(rig.id, limit=1):
            return "episode_recording"
        return None

    def arm(self, rig_id: str, for_s: float, *, by: str | None = None) -> ArmRecord:
        """Arm ``rig_id`` for ``for_s`` seconds (0 disarms), then start what waits for it."""
        self.rig(rig_id)
        with self.db.write() as uow:
            arm = uow.recalibrations.arm(rig_id, for_s=for_s, by=by)
        log.warning(
            "rig %s %s", rig_id,
            f"armed for automatic runs until {arm.armed_until:%Y-%m-%dT%H:%M:%SZ}"
            if arm.armed and arm.armed_until is not None else "disarmed",
        )  # fmt: skip
        if arm.armed:
            self.release_waiting(rig_id)
        return arm

    def arm_status(self, rig_id: str) -> dict[str, Any]:
        """The rig's arm, whether it needs one, why an automatic run would wait, what waits."""
        rig = self.rig(rig_id)
        with self.db.read() as uow:
            arm = uow.recalibrations.arm_state(rig_id)
            recording = uow.recalibrations.recording(rig_id)
            waiting = uow.recalibrations.waiting(rig_id)
            held = self.held_by(uow, rig)
        return {
            "rig_id": rig_id,
            "require_armed": requires_arm(rig.recalibration, rig.robot),
            "armed": arm.armed,
            "armed_at": _iso(arm.armed_at) if arm.armed else None,
            "armed_until": _iso(arm.armed_until) if arm.armed else None,
            "recording_episodes": recording,
            "held": held,
            "waiting_run": waiting[0].id if waiting else None,
        }

    def release_waiting(self, rig_id: str | None = None) -> list[RunRecord]:
        """Start each waiting run whose rig is now armed and idle (or no longer needs it)."""
        started: list[RunRecord] = []
        rigs = self.settings.rigs if rig_id is None else [self.rig(rig_id)]
        for rig in rigs:
            if self.robots.get(rig.id) is None:
                continue
            with self.db.write() as uow:
                waiting = uow.recalibrations.waiting(rig.id)
                if not waiting or self.held_by(uow, rig) is not None:
                    continue
                run = uow.recalibrations.release(waiting[0].id)
            if run is None:
                continue
            env = self.env(rig.id)
            log.info("run %s of %s released: the rig is armed and idle", run.id, rig.id)
            self.spawn(lambda env=env, run=run: self._execute(env, run))  # type: ignore[misc]
            started.append(run)
        return started

    def _supersede_waiting(self, uow: UnitOfWork, rig_id: str, kind: RunKind) -> None:
        """A manual run replaces the automatic run that waits for an arm (it never moved)."""
        for w in uow.recalibrations.waiting(rig_id):
            message = (
                f"a manual {kind} run replaced this run before it started (it was waiting for "
                "an arm); the robot never moved for it"
            )
            try:
                uow.recalibrations.finish(
                    w.id,
                    state="interrupted",
                    error={"code": "superseded", "message": message, "details": {"kind": kind}},
                    detail={"superseded_by_kind": kind},
                )
            except RunFinished:
                continue
            log.info("waiting run %s of %s superseded by a manual %s run", w.id, rig_id, kind)

    def _execute(self, env: RunEnv, run: RunRecord) -> None:
        try:
            if run.kind == "validation":
                self.validator(env, run)
            else:
                execute_run(env, run)
        except Exception as e:  # a run's own failures end the run; this is the last resort
            log.exception("run %s of %s crashed", run.id, run.rig_id)
            self._end_crashed(run, e)

    def _end_crashed(self, run: RunRecord, e: Exception) -> None:
        """End a crashed run ``interrupted`` (robot stopped), retrying while the database is
        away: a run whose failure could not be written (the database restarted mid-run) must
        not stay mid-way, holding the rig's 409, until the next restart."""
        stopped = send_stop(self.robots.get(run.rig_id))
        message = f"the run stopped on an error it could not record ({e}); start a new run"
        error: dict[str, Any] = {
            "code": "interrupted",
            "message": message,
            "details": {"cause": type(e).__name__},
            "stop_sent": stopped,
        }
        deadline = time.monotonic() + CRASH_END_WITHIN_S
        while True:
            try:
                with self.db.write() as uow:
                    uow.recalibrations.finish(run.id, state="interrupted", error=error)
                    record_recalibration_failed(
                        uow, rig_id=run.rig_id, run_id=run.id, error=message, now=uow.now()
                    )
            except RunFinished:
                return  # it was ended after all
            except (Unavailable, InsufficientStorage):
                if time.monotonic() > deadline:
                    log.error("run %s of %s stays unfinished until a restart", run.id, run.rig_id)
                    return
                threading.Event().wait(CRASH_RETRY_S)
                continue
            log.warning("crashed run %s of %s ended interrupted", run.id, run.rig_id)
            return

    # -- start-up -----------------------------------------------------------------------------

    def recover(self) -> list[RunRecord]:
        """Mark every run a crash left mid-way interrupted and send its robot stop (a run
        waiting for an arm keeps waiting)."""
        with self.db.read() as uow:
            left = uow.recalibrations.unfinished()
        out: list[RunRecord] = []
        for run in left:
            if run.state == "waiting_for_arm":
                continue  # it never moved the robot: it keeps waiting across the restart
            stopped = send_stop(self.robots.get(run.rig_id))
            message = (
                f"the service stopped during this run (it was {run.state}); the active "
                "calibration is unchanged; start a new run"
            )
            error: dict[str, Any] = {
                "code": "interrupted",
                "message": message,
                "details": {"state": run.state, "poses_done": run.poses_done},
                "stop_sent": stopped,
            }
            try:
                with self.db.write() as uow:
                    done = uow.recalibrations.finish(run.id, state="interrupted", error=error)
                    record_recalibration_failed(
                        uow, rig_id=run.rig_id, run_id=run.id, error=message, now=uow.now()
                    )
            except RunFinished:
                continue
            log.warning("run %s of %s was interrupted; stop sent: %s", run.id, run.rig_id, stopped)
            out.append(done)
        return out

    # -- triggers -----------------------------------------------------------------------------

    def poll(self) -> list[RunRecord]:
        """The daemon's periodic job: drift triggers, then the waiting runs now free to go."""
        return self.check_drift() + self.release_waiting()

    def check_drift(self) -> list[RunRecord]:
        """One run per firing drift alert of each rig with ``auto_on_drift`` (a run that
        waits for an arm counts as started)."""
        started: list[RunRecord] = []
        for rig in self.settings.rigs:
            if not rig.recalibration.auto_on_drift or self.robots.get(rig.id) is None:
                continue
            with self.db.read() as uow:
                firing = [a for a in uow.alerts.firing(rig.id) if a.kind in DRIFT_KINDS]
                fresh = [a for a in firing if uow.recalibrations.for_alert(rig.id, a.id) is None]
            if not fresh:
                continue
            alert = min(fresh, key=lambda a: a.started_at)
            try:
                started.append(
                    self.start(
                        rig.id,
                        reason=f"drift alert {alert.id}: {alert.summary}"[:500],
                        trigger="drift",
                        alert_id=alert.id,
                    )
                )
            except RunInProgress:
                continue  # the next check starts it once the rig is free
        return started

    def scheduled(self, rig_id: str) -> RunRecord | None:
        """The cron job of ``rig_id``: start a scheduled run (skipped while one runs)."""
        cron = self.rig(rig_id).recalibration.schedule_cron
        try:
            return self.start(rig_id, reason=f"schedule {cron}", trigger="schedule")
        except RunInProgress:
            log.warning("scheduled run of %s skipped: a run is in progress", rig_id)
            return None

    def install(self, scheduler: JobScheduler, *, poll_s: float = POLL_S) -> None:
        """Add the drift check and release of waiting runs (every ``poll_s``) and each rig's
        ``schedule_cron`` job."""
        scheduler.add_interval("recalibration-drift", self.poll, seconds=poll_s)
        for rig in self.settings.rigs:
            cron = rig.recalibration.schedule_cron
            if cron and self.robots.get(rig.id) is not None:
                scheduler.add_cron(
                    f"recalibration-schedule-{rig.id}", self._cron_job(rig.id), cron=cron
                )

    def _cron_job(self, rig_id: str) -> Callable[[], object]:
        return lambda: self.scheduled(rig_id)


def _iso(dt: Any) -> str | None:
    return None if dt is None else dt.isoformat().replace("+00:00", "Z")


class JobScheduler(Protocol):
    """The part of the daemon's scheduler (``service.daemon.scheduler``) used here."""

    def add_interval(self, job_id: str, func: Callable[[], object], *, seconds: float) -> None:
        """Run ``func`` every ``seconds``."""

    def add_cron(self, job_id: str, func: Callable[[], object], *, cron: str) -> None:
        """Run ``func`` on a 5-field crontab, in UTC."""
