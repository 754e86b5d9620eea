"""Offline jobs (``kind: intrinsics``): queued, running, then succeeded or failed.

A job's ``input`` names what it works on (the spooled image files, the camera, the board); a
job that was queued or running when the daemon stopped is found again by :meth:`unfinished`
and re-run, so an accepted job survives a restart.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.errors import NotFound
from service.storage.repos.rigs import RigRepository
from service.storage.tables import Job


@dataclass(frozen=True, slots=True, kw_only=True)
class JobRecord:
    id: int
    rig_id: str
    camera_id: str | None
    kind: str
    state: str
    input: dict[str, Any]
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    result_version: int | None
    report: dict[str, Any] | None
    error: dict[str, Any] | None


class JobRepository:
    def __init__(self, session: Session, rigs: RigRepository, clock: Callable[[], float]) -> None:
        self.s = session
        self.rigs = rigs
        self.clock = clock

    def create(
        self, rig_id: str, *, kind: str, camera_id: str | None, input: dict[str, Any]
    ) -> JobRecord:
        """A new queued job."""
        self.rigs.require(rig_id)
        row = Job(
            rig_id=rig_id,
            camera_id=camera_id,
            kind=kind,
            state="queued",
            input=input,
            created_at=self._now(),
        )
        self.s.add(row)
        self.s.flush()
        return _record(row)

    def get(self, job_id: int, *, rig_id: str | None = None) -> JobRecord:
        return _record(self._row(job_id, rig_id))

    def unfinished(self, *, kind: str) -> list[JobRecord]:
        """Queued and running jobs of ``kind``, oldest first (what a restart re-runs)."""
        rows = self.s.scalars(
            select(Job)
            .where(Job.kind == kind, Job.state.in_(("queued", "running")))
            .order_by(Job.id)
        )
        return [_record(r) for r in rows]

    def claim_next(self, *, kind: str) -> JobRecord | None:
        """The oldest queued job of ``kind``, now ``running`` (None when none waits).

        On PostgreSQL a row another daemon is claiming is skipped; SQLite writers are serial.
        """
        row = self.s.scalars(
            select(Job)
            .where(Job.kind == kind, Job.state == "queued")
            .order_by(Job.id)
            .limit(1)
            .with_for_update(skip_locked=True)
        ).first()
        if row is None:
            return None
        row.state = "running"
        row.started_at = self._now()
        row.error = None
        self.s.flush()
        return _record(row)

    def requeue(self, job_id: int) -> JobRecord:
        """A job that was running when its daemon stopped: queued again, to be re-run."""
        row = self._row(job_id, None)
        row.state = "queued"
        row.started_at = None
        self.s.flush()
        return _record(row)

    def succeed(
        self, job_id: int, *, result_version: int | None, report: dict[str, Any]
    ) -> JobRecord:
        row = self._row(job_id, None)
        row.state = "succeeded"
        row.finished_at = self._now()
        row.result_version_id = result_version
        row.report = report
        self.s.flush()
        return _record(row)

    def fail(
        self, job_id: int, *, error: dict[str, Any], report: dict[str, Any] | None = None
    ) -> JobRecord:
        row = self._row(job_id, None)
        row.state = "failed"
        row.finished_at = self._now()
        row.error = error
        if report is not None:
            row.report = report
        self.s.flush()
        return _record(row)

    def _row(self, job_id: int, rig_id: str | None) -> Job:
        row = self.s.get(Job, job_id)
        if row is None or (rig_id is not None and row.rig_id != rig_id):
            where = f" of rig {rig_id!r}" if rig_id is not None else ""
            raise NotFound(f"no job {job_id}{where}", details={"job_id": job_id})
        return row

    def _now(self) -> datetime:
        return datetime.fromtimestamp(self.clock(), UTC)


def _record(row: Job) -> JobRecord:
    return JobRecord(
        id=row.id,
        rig_id=row.rig_id,
        camera_id=row.camera_id,
        kind=row.kind,
        state=row.state,
        input=row.input,
        created_at=row.created_at,
        started_at=row.started_at,
        finished_at=row.finished_at,
        result_version=row.result_version_id,
        report=row.report,
        error=row.error,
    )
