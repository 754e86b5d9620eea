"""Episodes: start pins the active version and is idempotent; end; listing; their metrics."""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.errors import BadInput, Conflict, NotFound
from service.storage.records import EpisodeRecord, EpisodeStart, MetricRecord
from service.storage.repos.rigs import RigRepository
from service.storage.tables import CalibrationVersion, Episode, Metric


class EpisodeRepository:
    def __init__(self, session: Session, rigs: RigRepository, clock: Callable[[], float]) -> None:
        self.s = session
        self.rigs = rigs
        self.clock = clock

    def start(
        self, rig_id: str, episode_id: str, started_at: float, *, gate: dict[str, Any] | None = None
    ) -> EpisodeStart:
        """Record an episode and pin the version active now.

        Repeating the same start returns the same episode (``created=False``); the same id
        with another ``started_at`` is a conflict.
        """
        self.rigs.lock(rig_id)
        row = self._find(rig_id, episode_id)
        if row is not None:
            if row.started_at != started_at:
                raise Conflict(
                    f"episode {episode_id!r} already started at {row.started_at}, not at "
                    f"{started_at}; use a new episode_id for a new episode",
                    details={"episode_id": episode_id, "started_at": row.started_at},
                )
            return EpisodeStart(episode=_record(row), created=False)
        active_id = self.s.scalars(
            select(CalibrationVersion.id).where(
                CalibrationVersion.rig_id == rig_id, CalibrationVersion.status == "active"
            )
        ).first()
        row = Episode(
            rig_id=rig_id,
            episode_id=episode_id,
            started_at=started_at,
            status="recording",
            flagged=False,
            calibration_version_id=active_id,
            gate=gate,
            created_at=self._now(),
        )
        self.s.add(row)
        self.s.flush()
        return EpisodeStart(episode=_record(row), created=True)

    def end(self, rig_id: str, episode_id: str, ended_at: float) -> EpisodeRecord:
        """Mark the episode ended (status ``analyzing``); repeating the same end is harmless."""
        self.rigs.lock(rig_id)
        row = self._require(rig_id, episode_id)
        if ended_at < row.started_at:
            raise BadInput(
                f"ended_at {ended_at} is before the episode's started_at {row.started_at}",
                details={"ended_at": ended_at, "started_at": row.started_at},
            )
        if row.ended_at is not None:
            if row.ended_at != ended_at:
                raise Conflict(
                    f"episode {episode_id!r} already ended at {row.ended_at}",
                    details={"episode_id": episode_id, "ended_at": row.ended_at},
                )
            return _record(row)
        row.ended_at = ended_at
        row.ended_received_at = self._now()
        if row.status == "recording":
            row.status = "analyzing"
        self.s.flush()
        return _record(row)

    def get(self, rig_id: str, episode_id: str) -> EpisodeRecord:
        return _record(self._require(rig_id, episode_id))

    def recent(
        self,
        rig_id: str,
        *,
        flagged: bool | None = None,
        since: float | None = None,
        limit: int = 100,
    ) -> list[EpisodeRecord]:
        """Newest first (by ``started_at``)."""
        self.rigs.require(rig_id)
        q = select(Episode).where(Episode.rig_id == rig_id)
        if flagged is not None:
            q = q.where(Episode.flagged.is_(flagged))
        if since is not None:
            q = q.where(Episode.started_at >= since)
        q = q.order_by(Episode.started_at.desc(), Episode.pk.desc()).limit(limit)
        return [_record(r) for r in self.s.scalars(q)]

    def metrics(self, episode_pk: int) -> list[MetricRecord]:
        rows = self.s.scalars(
            select(Metric).where(Metric.episode_pk == episode_pk).order_by(Metric.id)
        )
        return [
            MetricRecord(
                camera_id=m.camera_id,
                kind=m.kind,
                value=m.value,
                unit=m.unit,
                threshold=m.threshold,
                flagged=m.flagged,
                n_samples=m.n_samples,
                detail=m.detail,
            )
            for m in rows
        ]

    def _find(self, rig_id: str, episode_id: str) -> Episode | None:
        return self.s.scalars(
            select(Episode).where(Episode.rig_id == rig_id, Episode.episode_id == episode_id)
        ).first()

    def _require(self, rig_id: str, episode_id: str) -> Episode:
        self.rigs.require(rig_id)
        row = self._find(rig_id, episode_id)
        if row is None:
            raise NotFound(
                f"rig {rig_id!r} has no episode {episode_id!r}",
                details={"rig_id": rig_id, "episode_id": episode_id},
            )
        return row

    def _now(self) -> datetime:
        return datetime.fromtimestamp(self.clock(), UTC)


def _record(row: Episode) -> EpisodeRecord:
    return EpisodeRecord(
        pk=row.pk,
        rig_id=row.rig_id,
        episode_id=row.episode_id,
        started_at=row.started_at,
        ended_at=row.ended_at,
        status=row.status,
        flagged=row.flagged,
        calibration_version=row.calibration_version_id,
        gate=row.gate,
    )
