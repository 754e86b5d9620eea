"""Calibration versions: immutable, exactly one active per rig, atomic activation."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.calibration.model import CameraCalibration, TagReference
from service.errors import BadInput, Conflict, NotFound
from service.storage.records import VersionRecord
from service.storage.repos.rigs import RigRepository
from service.storage.tables import Activation, CalibrationVersion, EstablishedReferenceRow


class CalibrationRepository:
    def __init__(
        self,
        session: Session,
        rigs: RigRepository,
        clock: Callable[[], float],
        *,
        on_activated: Callable[[VersionRecord], object] | None = None,
    ) -> None:
        self.s = session
        self.rigs = rigs
        self.clock = clock
        #: called in the activation's transaction once a version became active (alerts hook)
        self.on_activated = on_activated

    def create(
        self,
        rig_id: str,
        *,
        cameras: Sequence[CameraCalibration],
        tag_references: Sequence[TagReference] = (),
        source: str = "import",
        validation: dict[str, Any] | None = None,
        parent_id: int | None = None,
        note: str | None = None,
    ) -> VersionRecord:
        """A new candidate version; ``parent_id`` defaults to the version active now."""
        self.rigs.require(rig_id)
        ids = [c.camera_id for c in cameras]
        if len(set(ids)) != len(ids):
            raise BadInput("a version lists each camera once", details={"camera_ids": ids})
        if parent_id is None:
            active = self._active_row(rig_id)
            parent_id = active.id if active else None
        row = CalibrationVersion(
            rig_id=rig_id,
            created_at=self._now(),
            source=source,
            status="candidate",
            parent_id=parent_id,
            cameras=[c.to_json() for c in cameras],
            tag_references=[t.to_json() for t in tag_references],
            validation=validation,
            note=note,
        )
        self.s.add(row)
        self.s.flush()
        return self._full(row)

    def get(self, rig_id: str, version_id: int) -> VersionRecord:
        return self._full(self._row(rig_id, version_id))

    def history(self, rig_id: str, *, limit: int = 100, offset: int = 0) -> list[VersionRecord]:
        """Newest first."""
        self.rigs.require(rig_id)
        rows = self.s.scalars(
            select(CalibrationVersion)
            .where(CalibrationVersion.rig_id == rig_id)
            .order_by(CalibrationVersion.id.desc())
            .limit(limit)
            .offset(offset)
        )
        return [self._full(r) for r in rows]

    def active(self, rig_id: str) -> VersionRecord | None:
        row = self._active_row(rig_id)
        return self._full(row) if row else None

    def active_at(self, rig_id: str, t_s: float) -> VersionRecord | None:
        """The version that was active at Unix time ``t_s`` (None before the first activation)."""
        self.rigs.require(rig_id)
        version_id = self.s.scalars(
            select(Activation.version_id)
            .where(Activation.rig_id == rig_id, Activation.at_s <= t_s)
            .order_by(Activation.at_s.desc(), Activation.id.desc())
            .limit(1)
        ).first()
        return None if version_id is None else self.get(rig_id, version_id)

    def activate(self, rig_id: str, version_id: int) -> VersionRecord:
        """Make ``version_id`` the rig's one active version (also how a rollback is done).

        The rig's row is locked first, so concurrent activations queue up; the partial unique
        index on active versions is the last line of defence.
        """
        self.rigs.lock(rig_id)
        target = self._row(rig_id, version_id)
        if target.status == "active":
            return self._full(target)
        if target.status == "rejected":
            raise Conflict(
                f"version {version_id} was rejected and cannot be activated; import a new one",
                details={"version_id": version_id, "status": target.status},
            )
        now_s = self.clock()
        now = datetime.fromtimestamp(now_s, UTC)
        current = self._active_row(rig_id)
        if current is not None:
            current.status = "superseded"
            current.superseded_at = now
            self.s.flush()
        target.status = "active"
        target.activated_at = now
        target.superseded_at = None
        self.s.add(
            Activation(
                rig_id=rig_id,
                version_id=target.id,
                previous_id=current.id if current else None,
                at_s=now_s,
                at=now,
            )
        )
        self.s.flush()
        record = self._full(target)
        if self.on_activated is not None:
            self.on_activated(record)
        return record

    def reject(
        self, rig_id: str, version_id: int, *, validation: dict[str, Any] | None = None
    ) -> VersionRecord:
        """Mark a candidate as rejected (a failed validation); active versions cannot be."""
        row = self._row(rig_id, version_id)
        if row.status != "candidate":
            raise Conflict(
                f"only a candidate can be rejected; version {version_id} is {row.status}",
                details={"version_id": version_id, "status": row.status},
            )
        row.status = "rejected"
        if validation is not None:
            row.validation = validation
        self.s.flush()
        return self._full(row)

    def _row(self, rig_id: str, version_id: int) -> CalibrationVersion:
        self.rigs.require(rig_id)
        row = self.s.scalars(
            select(CalibrationVersion).where(
                CalibrationVersion.id == version_id, CalibrationVersion.rig_id == rig_id
            )
        ).first()
        if row is None:
            raise NotFound(
                f"rig {rig_id!r} has no calibration version {version_id}; "
                f"GET /v1/rigs/{rig_id}/calibrations lists them",
                details={"rig_id": rig_id, "version_id": version_id},
            )
        return row

    def _active_row(self, rig_id: str) -> CalibrationVersion | None:
        return self.s.scalars(
            select(CalibrationVersion).where(
                CalibrationVersion.rig_id == rig_id, CalibrationVersion.status == "active"
            )
        ).first()

    def _now(self) -> datetime:
        return datetime.fromtimestamp(self.clock(), UTC)

    def _full(self, row: CalibrationVersion) -> VersionRecord:
        """The version with the tag references established for it since (their own rows)."""
        rec = _record(row)
        extra = self.s.scalars(
            select(EstablishedReferenceRow)
            .where(EstablishedReferenceRow.version_id == row.id)
            .order_by(EstablishedReferenceRow.id)
        ).all()
        if not extra:
            return rec
        have = {(t.tag_id, t.camera_id) for t in rec.tag_references}
        more = tuple(
            TagReference(
                tag_id=e.tag_id,
                camera_id=e.camera_id,
                T_base_tag=np.asarray(e.T_base_tag, dtype=np.float64),
                n_frames=e.n_frames,
            )
            for e in extra
            if (e.tag_id, e.camera_id) not in have
        )
        return dataclasses.replace(rec, tag_references=rec.tag_references + more)


def _record(row: CalibrationVersion) -> VersionRecord:
    return VersionRecord(
        id=row.id,
        rig_id=row.rig_id,
        created_at=row.created_at,
        source=row.source,
        status=row.status,
        activated_at=row.activated_at,
        superseded_at=row.superseded_at,
        parent_id=row.parent_id,
        cameras=tuple(CameraCalibration.from_json(c) for c in row.cameras),
        tag_references=tuple(TagReference.from_json(t) for t in row.tag_references),
        validation=row.validation,
        note=row.note,
    )
