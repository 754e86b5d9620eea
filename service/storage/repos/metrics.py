"""Episode analysis results: metrics, the episode's verdict, established references, series."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import and_, func, select
from sqlalchemy.orm import Session

from service.calibration.model import TagReference
from service.storage.records import MetricRecord
from service.storage.tables import Episode, EstablishedReferenceRow, Metric


@dataclass(frozen=True, slots=True, kw_only=True)
class DriftPoint:
    """One metric value in a time series (``timestamp``: the episode's end, robot time)."""

    camera_id: str
    kind: str
    episode_id: str | None
    timestamp: float | None
    value: float | None
    unit: str
    threshold: float | None
    flagged: bool
    n_samples: int
    calibration_version: int | None
    detail: dict[str, Any]


@dataclass(frozen=True, slots=True, kw_only=True)
class MetricIn:
    """A metric to store (``camera_id`` None: the whole rig, stored as ``""``)."""

    camera_id: str | None
    kind: str
    value: float | None
    unit: str
    threshold: float | None
    flagged: bool
    n_samples: int
    detail: dict[str, Any]


class MetricRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def lock_episode(self, episode_pk: int) -> str | None:
        """Lock the episode's row for its verdict; returns its status (None: gone)."""
        return self.s.scalars(
            select(Episode.status).where(Episode.pk == episode_pk).with_for_update()
        ).first()

    def record(
        self,
        *,
        rig_id: str,
        episode_pk: int,
        version_id: int | None,
        metrics: Sequence[MetricIn],
        status: str,
        flagged: bool,
        timestamp: float | None,
        now: datetime,
    ) -> None:
        """Store an episode's metrics and its verdict (``ok|flagged|insufficient_data``)."""
        for m in metrics:
            self.s.add(
                Metric(
                    rig_id=rig_id,
                    episode_pk=episode_pk,
                    calibration_version_id=version_id,
                    camera_id=m.camera_id or "",
                    kind=m.kind,
                    value=m.value,
                    unit=m.unit,
                    threshold=m.threshold,
                    flagged=m.flagged,
                    n_samples=m.n_samples,
                    detail=m.detail,
                    timestamp=timestamp,
                    created_at=now,
                )
            )
        ep = self.s.get(Episode, episode_pk)
        if ep is not None:
            ep.status = status
            ep.flagged = flagged
            ep.analyzed_at = now
        self.s.flush()

    def series(
        self,
        rig_id: str,
        *,
        camera_id: str | None = None,
        kind: str | None = None,
        since: float | None = None,
        limit: int = 1000,
    ) -> list[DriftPoint]:
        """The newest ``limit`` values, returned oldest first."""
        q = (
            select(Metric, Episode.episode_id)
            .outerjoin(Episode, Episode.pk == Metric.episode_pk)
            .where(Metric.rig_id == rig_id)
        )
        if camera_id is not None:
            q = q.where(Metric.camera_id == camera_id)
        if kind is not None:
            q = q.where(Metric.kind == kind)
        if since is not None:
            q = q.where(Metric.timestamp >= since)
        rows = self.s.execute(q.order_by(Metric.id.desc()).limit(limit)).all()
        return [_point(m, ep) for m, ep in reversed(rows)]

    def latest(self, rig_id: str) -> dict[str, list[MetricRecord]]:
        """Per camera, its newest value of each kind."""
        newest = (
            select(func.max(Metric.id).label("id"))
            .where(Metric.rig_id == rig_id)
            .group_by(Metric.camera_id, Metric.kind)
            .subquery()
        )
        rows = self.s.scalars(
            select(Metric).join(newest, and_(Metric.id == newest.c.id)).order_by(Metric.id)
        )
        out: dict[str, list[MetricRecord]] = {}
        for m in rows:
            out.setdefault(m.camera_id, []).append(_metric(m))
        return out

    def history(
        self, rig_id: str, *, version_id: int, camera_id: str, kind: str, before_pk: int, limit: int
    ) -> list[float | None]:
        """Values of ``kind`` of earlier episodes pinned to ``version_id``, oldest first."""
        rows = self.s.execute(
            select(Metric.value)
            .join(Episode, Episode.pk == Metric.episode_pk)
            .where(
                Metric.rig_id == rig_id,
                Metric.calibration_version_id == version_id,
                Metric.camera_id == camera_id,
                Metric.kind == kind,
                Metric.episode_pk < before_pk,
            )
            .order_by(Episode.started_at.desc(), Metric.id.desc())
            .limit(limit)
        ).all()
        return [None if v is None else float(v) for (v,) in reversed(rows)]

    # -- references established from an episode ----------------------------------------------

    def add_references(
        self,
        *,
        rig_id: str,
        version_id: int,
        references: Sequence[TagReference],
        episode_pk: int | None,
        now: datetime,
    ) -> int:
        """Keep references the version lacked; one already kept for (tag, camera) stays."""
        have = {(r.tag_id, r.camera_id) for r in self.references([version_id])[version_id]}
        n = 0
        for ref in references:
            if (ref.tag_id, ref.camera_id) in have:
                continue
            self.s.add(
                EstablishedReferenceRow(
                    version_id=version_id,
                    rig_id=rig_id,
                    tag_id=ref.tag_id,
                    camera_id=ref.camera_id,
                    T_base_tag=ref.T_base_tag.tolist(),
                    n_frames=ref.n_frames,
                    episode_pk=episode_pk,
                    created_at=now,
                )
            )
            have.add((ref.tag_id, ref.camera_id))
            n += 1
        self.s.flush()
        return n

    def references(self, version_ids: Sequence[int]) -> dict[int, list[TagReference]]:
        """Established references per version id (every id given gets a list)."""
        out: dict[int, list[TagReference]] = {v: [] for v in version_ids}
        if not version_ids:
            return out
        rows = self.s.scalars(
            select(EstablishedReferenceRow)
            .where(EstablishedReferenceRow.version_id.in_(list(version_ids)))
            .order_by(EstablishedReferenceRow.id)
        )
        for r in rows:
            out[r.version_id].append(
                TagReference(
                    tag_id=r.tag_id,
                    camera_id=r.camera_id,
                    T_base_tag=r.T_base_tag,  # type: ignore[arg-type]
                    n_frames=r.n_frames,
                )
            )
        return out


def _metric(m: Metric) -> MetricRecord:
    return MetricRecord(
        camera_id=m.camera_id,
        kind=m.kind,
        value=m.value,
        unit=m.unit,
        threshold=m.threshold,
        flagged=m.flagged,
        n_samples=m.n_samples,
        detail=m.detail,
    )


def _point(m: Metric, episode_id: str | None) -> DriftPoint:
    return DriftPoint(
        camera_id=m.camera_id,
        kind=m.kind,
        episode_id=episode_id,
        timestamp=m.timestamp,
        value=m.value,
        unit=m.unit,
        threshold=m.threshold,
        flagged=m.flagged,
        n_samples=m.n_samples,
        calibration_version=m.calibration_version_id,
        detail=m.detail,
    )
