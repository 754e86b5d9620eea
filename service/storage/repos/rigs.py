"""Rigs and their cameras, as the configuration describes them."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.errors import NotFound
from service.storage.records import CameraRecord, RigRecord
from service.storage.tables import Camera, Rig


class RigRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def sync(self, rigs: Sequence[RigRecord], *, now: datetime | None = None) -> None:
        """Make the rigs and cameras tables match the configuration (absent ones stay, marked)."""
        now = now or datetime.now(UTC)
        existing = {r.id: r for r in self.s.scalars(select(Rig))}
        wanted = {r.id for r in rigs}
        for rid, old in existing.items():
            if rid not in wanted:
                old.in_config = False
        for rig in rigs:
            row = existing.get(rig.id)
            if row is None:
                row = Rig(id=rig.id, created_at=now)
                self.s.add(row)
            row.robot_adapter = rig.robot_adapter
            row.in_config = True
            row.updated_at = now
        self.s.flush()
        for rig in rigs:
            cams = {c.id: c for c in self.s.scalars(select(Camera).where(Camera.rig_id == rig.id))}
            for cid, old_cam in cams.items():
                if rig.camera(cid) is None:
                    old_cam.in_config = False
            for c in rig.cameras:
                crow = cams.get(c.camera_id)
                if crow is None:
                    crow = Camera(rig_id=rig.id, id=c.camera_id)
                    self.s.add(crow)
                crow.serial = c.serial
                crow.role = c.role
                crow.parent = c.parent
                crow.width = c.width
                crow.height = c.height
                crow.model = c.model
                crow.in_config = True
        self.s.flush()

    def all(self) -> list[RigRecord]:
        rows = self.s.scalars(select(Rig).order_by(Rig.id)).all()
        cams = self.s.scalars(select(Camera).order_by(Camera.rig_id, Camera.id)).all()
        return [_rig(r, [c for c in cams if c.rig_id == r.id]) for r in rows]

    def get(self, rig_id: str) -> RigRecord | None:
        row = self.s.get(Rig, rig_id)
        if row is None:
            return None
        cams = self.s.scalars(select(Camera).where(Camera.rig_id == rig_id).order_by(Camera.id))
        return _rig(row, list(cams))

    def require(self, rig_id: str) -> RigRecord:
        rig = self.get(rig_id)
        if rig is None:
            raise NotFound(
                f"no rig {rig_id!r}; GET /v1/rigs lists the configured rigs",
                details={"rig_id": rig_id},
            )
        return rig

    def lock(self, rig_id: str) -> None:
        """Serialise writers of one rig (row lock on PostgreSQL; SQLite writers already are).

        ``FOR NO KEY UPDATE``: lockers still queue behind each other, but the lock does not
        conflict with the ``FOR KEY SHARE`` lock every insert referencing the rig takes (a
        version, an episode, a frame). With ``FOR UPDATE``, an import that inserts a version
        and then locks the rig to activate it deadlocks against another doing the same.
        """
        stmt = select(Rig).where(Rig.id == rig_id).with_for_update(key_share=True)
        row = self.s.scalars(stmt).first()
        if row is None:
            raise NotFound(f"no rig {rig_id!r}", details={"rig_id": rig_id})


def _rig(row: Rig, cams: Sequence[Camera]) -> RigRecord:
    return RigRecord(
        id=row.id,
        robot_adapter=row.robot_adapter,
        in_config=row.in_config,
        cameras=tuple(
            CameraRecord(
                camera_id=c.id,
                serial=c.serial,
                role=c.role,
                parent=c.parent,
                width=c.width,
                height=c.height,
                model=c.model,
                in_config=c.in_config,
            )
            for c in cams
        ),
    )
