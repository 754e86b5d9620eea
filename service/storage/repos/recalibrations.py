"""Recalibration and validation runs, and the validation reports stored on versions.

At most one unfinished run per rig: the partial unique index ``uq_recalibration_runs_one_running``
holds it, and :meth:`RecalibrationRepository.create` turns its violation into
``RunInProgress`` (409 ``recalibration_running``). A validation-only run is a row of the same
table with ``detail.kind = "validation"`` (it drives the same robot, so it excludes a
recalibration and the other way round); its report is a row of ``validation_reports`` keyed by
the version it validated (versions themselves are never edited).

An automatic run of a rig that requires arming is created ``waiting_for_arm`` (it holds the rig's
one unfinished slot, so a restart or a second daemon never makes two) and :meth:`release` moves it
to ``queued`` once the rig is armed and idle. The arm itself is a row of ``rig_arms`` (migration
0007): until when an operator armed the rig; an arm in the past is no arm.
"""

from __future__ import annotations

import builtins
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, Literal

from sqlalchemy import Boolean, ForeignKey, Index, Integer, String, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Mapped, Session, mapped_column

from service.errors import NotFound, RunInProgress
from service.storage.repos.rigs import RigRepository
from service.storage.tables import (
    RUN_ACTIVE_STATES,
    RUN_STATES,
    Base,
    Episode,
    RecalibrationRun,
)
from service.storage.types import Json, UTCDateTime

RunKind = Literal["recalibration", "validation"]
FINAL_STATES = tuple(s for s in RUN_STATES if s not in RUN_ACTIVE_STATES)


class ValidationReportRow(Base):
    """A validation run's report on a version (migration 0004; kept here beside its repository)."""

    __tablename__ = "validation_reports"
    __table_args__ = (Index("ix_validation_reports_version", "rig_id", "version_id", "id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(String(64), ForeignKey("rigs.id", ondelete="CASCADE"))
    version_id: Mapped[int] = mapped_column(ForeignKey("calibration_versions.id"))
    run_id: Mapped[int | None] = mapped_column(ForeignKey("recalibration_runs.id"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    passed: Mapped[bool] = mapped_column(Boolean)
    report: Mapped[dict[str, Any]] = mapped_column(Json)


class RigArmRow(Base):
    """Until when an operator armed a rig for automatic runs (migration 0007)."""

    __tablename__ = "rig_arms"

    rig_id: Mapped[str] = mapped_column(
        String(64), ForeignKey("rigs.id", ondelete="CASCADE"), primary_key=True
    )
    armed_at: Mapped[datetime] = mapped_column(UTCDateTime())
    armed_until: Mapped[datetime] = mapped_column(UTCDateTime())
    armed_by: Mapped[str | None] = mapped_column(String(200), nullable=True)


@dataclass(frozen=True, slots=True, kw_only=True)
class ArmRecord:
    """A rig's arm: ``armed`` while ``armed_until`` is in the future (service clock)."""

    rig_id: str
    armed: bool
    armed_at: datetime | None
    armed_until: datetime | None
    armed_by: str | None


@dataclass(frozen=True, slots=True, kw_only=True)
class RunRecord:
    """A run as stored (API.md's recalibration run object is rendered from it)."""

    id: int
    rig_id: str
    kind: RunKind
    reason: str
    trigger: str
    state: str
    poses_done: int
    poses_total: int
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    heartbeat_at: datetime | None
    result_version_id: int | None
    validation: dict[str, Any] | None = field(default=None)
    error: dict[str, Any] | None = field(default=None)
    detail: dict[str, Any] = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        return self.state in FINAL_STATES

    @property
    def alert_id(self) -> str | None:
        """The drift alert that triggered this run, if one did."""
        value = self.detail.get("alert_id")
        return None if value is None else str(value)


@dataclass(frozen=True, slots=True, kw_only=True)
class ValidationReportRecord:
    id: int
    rig_id: str
    version_id: int
    run_id: int | None
    created_at: datetime
    passed: bool
    report: dict[str, Any]


class RecalibrationRepository:
    def __init__(self, session: Session, rigs: RigRepository, clock: Callable[[], float]) -> None:
        self.s = session
        self.rigs = rigs
        self.clock = clock

    def create(
        self,
        rig_id: str,
        *,
        reason: str,
        trigger: str,
        poses_total: int,
        kind: RunKind = "recalibration",
        alert_id: str | None = None,
        waiting: bool = False,
    ) -> RunRecord:
        """A new queued run (``waiting``: ``waiting_for_arm``); ``RunInProgress`` while another
        run of the rig is unfinished."""
        self.rigs.require(rig_id)
        detail: dict[str, Any] = {"kind": kind}
        if alert_id is not None:
            detail["alert_id"] = alert_id
        row = RecalibrationRun(
            rig_id=rig_id,
            reason=reason,
            trigger=trigger,
            state="waiting_for_arm" if waiting else "queued",
            poses_done=0,
            poses_total=poses_total,
            created_at=self._now(),
            detail=detail,
        )
        try:
            with self.s.begin_nested():
                self.s.add(row)
                self.s.flush()
        except IntegrityError:
            running = self.running(rig_id)
            raise RunInProgress(
                f"rig {rig_id!r} already has a run in progress"
                + (f" (run {running.id}, {running.state})" if running else "")
                + "; wait for it to finish",
                details={"rig_id": rig_id, "run_id": running.id if running else None},
            ) from None
        return _record(row)

    def get(self, rig_id: str, run_id: int) -> RunRecord:
        return _record(self._row(rig_id, run_id))

    def by_id(self, run_id: int) -> RunRecord | None:
        row = self.s.get(RecalibrationRun, run_id)
        return None if row is None else _record(row)

    def list(
        self, rig_id: str, *, kind: RunKind | None = None, limit: int = 100, offset: int = 0
    ) -> builtins.list[RunRecord]:
        """Newest first; ``kind`` keeps recalibration or validation runs only."""
        self.rigs.require(rig_id)
        rows = self.s.scalars(
            select(RecalibrationRun)
            .where(RecalibrationRun.rig_id == rig_id)
            .order_by(RecalibrationRun.id.desc())
        )
        out = [_record(r) for r in rows]
        if kind is not None:
            out = [r for r in out if r.kind == kind]
        return out[offset : offset + limit]

    def running(self, rig_id: str) -> RunRecord | None:
        """The rig's unfinished run, if any."""
        row = self.s.scalars(
            select(RecalibrationRun).where(
                RecalibrationRun.rig_id == rig_id,
                RecalibrationRun.state.in_(RUN_ACTIVE_STATES),
            )
        ).first()
        return None if row is None else _record(row)

    def waiting(self, rig_id: str | None = None) -> builtins.list[RunRecord]:
        """The runs waiting for an arm (of one rig), oldest first."""
        q = select(RecalibrationRun).where(RecalibrationRun.state == "waiting_for_arm")
        if rig_id is not None:
            q = q.where(RecalibrationRun.rig_id == rig_id)
        return [_record(r) for r in self.s.scalars(q.order_by(RecalibrationRun.id))]

    def release(self, run_id: int) -> RunRecord | None:
        """Move a waiting run to ``queued`` (None when it no longer waits: another process
        released or ended it)."""
        row = self.s.get(RecalibrationRun, run_id, with_for_update=True)
        if row is None or row.state != "waiting_for_arm":
            return None
        row.state = "queued"
        row.detail = {**(row.detail or {}), "released_at": self._now().timestamp()}
        self.s.flush()
        return _record(row)

    # -- arming -----------------------------------------------------------------------------------

    def arm(self, rig_id: str, *, for_s: float, by: str | None = None) -> ArmRecord:
        """Arm the rig for ``for_s`` seconds from now (0 disarms); replaces any earlier arm."""
        self.rigs.require(rig_id)
        now = self._now()
        row = self.s.get(RigArmRow, rig_id, with_for_update=True)
        if for_s <= 0:
            if row is not None:
                self.s.delete(row)
                self.s.flush()
            return self.arm_state(rig_id)
        until = datetime.fromtimestamp(now.timestamp() + for_s, UTC)
        if row is None:
            row = RigArmRow(rig_id=rig_id, armed_at=now, armed_until=until, armed_by=by)
            self.s.add(row)
        else:
            row.armed_at, row.armed_until, row.armed_by = now, until, by
        self.s.flush()
        return self.arm_state(rig_id)

    def arm_state(self, rig_id: str) -> ArmRecord:
        """The rig's arm as of now (``armed`` false once it expired)."""
        row = self.s.get(RigArmRow, rig_id)
        if row is None:
            return ArmRecord(
                rig_id=rig_id, armed=False, armed_at=None, armed_until=None, armed_by=None
            )
        return ArmRecord(
            rig_id=rig_id,
            armed=row.armed_until > self._now(),
            armed_at=row.armed_at,
            armed_until=row.armed_until,
            armed_by=row.armed_by,
        )

    def recording(self, rig_id: str, *, limit: int = 10) -> builtins.list[str]:
        """Ids of the rig's episodes that record now (started, not ended), oldest first."""
        rows = self.s.scalars(
            select(Episode.episode_id)
            .where(Episode.rig_id == rig_id, Episode.status == "recording")
            .order_by(Episode.started_at)
            .limit(limit)
        )
        return builtins.list(rows)

    def unfinished(self) -> builtins.list[RunRecord]:
        """Every unfinished run of every rig (at start-up: the ones a crash left mid-way)."""
        rows = self.s.scalars(
            select(RecalibrationRun)
            .where(RecalibrationRun.state.in_(RUN_ACTIVE_STATES))
            .order_by(RecalibrationRun.id)
        )
        return [_record(r) for r in rows]

    def for_alert(self, rig_id: str, alert_id: str) -> RunRecord | None:
        """The run a drift alert triggered (at most one per firing alert; a waiting run that
        a manual validation replaced does not count: the alert still wants its recalibration)."""
        rows = self.s.scalars(
            select(RecalibrationRun).where(
                RecalibrationRun.rig_id == rig_id, RecalibrationRun.trigger == "drift"
            )
        )
        for r in rows:
            d = r.detail or {}
            if d.get("alert_id") == alert_id and d.get("superseded_by_kind") != "validation":
                return _record(r)
        return None

    def advance(
        self,
        run_id: int,
        *,
        state: str,
        poses_done: int | None = None,
        detail: dict[str, Any] | None = None,
    ) -> RunRecord:
        """Move an unfinished run to ``state`` (an unfinished one), with its progress."""
        row = self._unfinished_row(run_id)
        if state not in RUN_ACTIVE_STATES:
            raise ValueError(f"advance() takes an unfinished state, got {state!r}")
        now = self._now()
        if row.started_at is None and state != "queued":
            row.started_at = now
        row.state = state
        row.heartbeat_at = now
        if poses_done is not None:
            row.poses_done = poses_done
        if detail:
            row.detail = {**(row.detail or {}), **detail}
        self.s.flush()
        return _record(row)

    def finish(
        self,
        run_id: int,
        *,
        state: Literal["succeeded", "failed", "interrupted"],
        error: dict[str, Any] | None = None,
        validation: dict[str, Any] | None = None,
        result_version_id: int | None = None,
        detail: dict[str, Any] | None = None,
    ) -> RunRecord:
        """End a run (once: a finished run is never changed again)."""
        row = self._unfinished_row(run_id)
        now = self._now()
        row.state = state
        row.finished_at = now
        row.heartbeat_at = now
        row.error = error
        row.validation = validation
        row.result_version_id = result_version_id
        if detail:
            row.detail = {**(row.detail or {}), **detail}
        self.s.flush()
        return _record(row)

    # -- validation reports ----------------------------------------------------------------------

    def add_report(
        self, rig_id: str, version_id: int, *, run_id: int | None, report: dict[str, Any]
    ) -> ValidationReportRecord:
        row = ValidationReportRow(
            rig_id=rig_id,
            version_id=version_id,
            run_id=run_id,
            created_at=self._now(),
            passed=bool(report.get("passed")),
            report=report,
        )
        self.s.add(row)
        self.s.flush()
        return _report(row)

    def reports(
        self, rig_id: str, version_id: int | None = None
    ) -> builtins.list[ValidationReportRecord]:
        """Validation reports of the rig (of one version), newest first."""
        q = select(ValidationReportRow).where(ValidationReportRow.rig_id == rig_id)
        if version_id is not None:
            q = q.where(ValidationReportRow.version_id == version_id)
        rows = self.s.scalars(q.order_by(ValidationReportRow.id.desc()))
        return [_report(r) for r in rows]

    # -- internals -------------------------------------------------------------------------------

    def _row(self, rig_id: str, run_id: int) -> RecalibrationRun:
        self.rigs.require(rig_id)
        row = self.s.scalars(
            select(RecalibrationRun).where(
                RecalibrationRun.id == run_id, RecalibrationRun.rig_id == rig_id
            )
        ).first()
        if row is None:
            raise NotFound(
                f"rig {rig_id!r} has no run {run_id}; GET /v1/rigs/{rig_id}/recalibrations "
                "lists them",
                details={"rig_id": rig_id, "run_id": run_id},
            )
        return row

    def _unfinished_row(self, run_id: int) -> RecalibrationRun:
        row = self.s.get(RecalibrationRun, run_id, with_for_update=True)
        if row is None:
            raise NotFound(f"no run {run_id}", details={"run_id": run_id})
        if row.state not in RUN_ACTIVE_STATES:
            raise RunFinished(run_id, row.state)
        return row

    def _now(self) -> datetime:
        return datetime.fromtimestamp(self.clock(), UTC)


class RunFinished(Exception):
    """A run that ended (e.g. marked interrupted by another process) cannot change again."""

    def __init__(self, run_id: int, state: str) -> None:
        super().__init__(f"run {run_id} already ended ({state})")
        self.run_id = run_id
        self.state = state


def _record(row: RecalibrationRun) -> RunRecord:
    detail = dict(row.detail or {})
    kind: RunKind = "validation" if detail.get("kind") == "validation" else "recalibration"
    return RunRecord(
        id=row.id,
        rig_id=row.rig_id,
        kind=kind,
        reason=row.reason,
        trigger=row.trigger,
        state=row.state,
        poses_done=row.poses_done,
        poses_total=row.poses_total,
        created_at=row.created_at,
        started_at=row.started_at,
        finished_at=row.finished_at,
        heartbeat_at=row.heartbeat_at,
        result_version_id=row.result_version_id,
        validation=row.validation,
        error=row.error,
        detail=detail,
    )


def _report(row: ValidationReportRow) -> ValidationReportRecord:
    return ValidationReportRecord(
        id=row.id,
        rig_id=row.rig_id,
        version_id=row.version_id,
        run_id=row.run_id,
        created_at=row.created_at,
        passed=row.passed,
        report=row.report,
    )


__all__: Sequence[str] = (
    "FINAL_STATES",
    "ArmRecord",
    "RecalibrationRepository",
    "RunFinished",
    "RunRecord",
    "ValidationReportRecord",
)
