"""Compact detections: what one frame showed (tags, LED level), kept instead of the image."""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Text, cast, delete, select
from sqlalchemy.orm import Session

from service.storage.tables import Detection


@dataclass(frozen=True, slots=True, kw_only=True)
class DetectionRecord:
    frame_pk: int
    camera_id: str
    timestamp: float
    data: dict[str, Any]


class DetectionRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def add(
        self,
        *,
        frame_pk: int,
        rig_id: str,
        camera_id: str,
        episode_pk: int | None,
        timestamp: float,
        data: dict[str, Any],
        now: datetime,
    ) -> None:
        self.s.add(
            Detection(
                frame_id=frame_pk,
                rig_id=rig_id,
                camera_id=camera_id,
                episode_pk=episode_pk,
                timestamp=timestamp,
                data=data,
                created_at=now,
            )
        )
        self.s.flush()

    def of_episode(self, episode_pk: int) -> list[DetectionRecord]:
        """In time order."""
        rows = self.s.execute(
            select(
                Detection.frame_id,
                Detection.camera_id,
                Detection.timestamp,
                cast(Detection.data, Text),
            )
            .where(Detection.episode_pk == episode_pk)
            .order_by(Detection.timestamp, Detection.id)
        ).all()
        # JSON text parsed in one call (one call per row costs several times more)
        data = json.loads("[" + ",".join(r[3] for r in rows) + "]") if rows else []
        return [
            DetectionRecord(frame_pk=r[0], camera_id=r[1], timestamp=r[2], data=d)
            for r, d in zip(rows, data, strict=True)
        ]

    def delete_before(self, before: datetime) -> int:
        """Retention: detections stored before ``before``; returns how many went."""
        res = self.s.execute(delete(Detection).where(Detection.created_at < before))
        return int(getattr(res, "rowcount", 0) or 0)
