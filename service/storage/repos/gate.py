"""What the recording gate reads: the alerts firing for a rig."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.alerts.rules import Alert, AlertKind, Severity
from service.storage.tables import Alert as AlertRow


class GateReader:
    def __init__(self, session: Session) -> None:
        self.s = session

    def firing_alerts(self, rig_id: str) -> list[Alert]:
        """Every alert of ``rig_id`` that fires now, oldest first."""
        rows = self.s.scalars(
            select(AlertRow)
            .where(AlertRow.rig_id == rig_id, AlertRow.state == "firing")
            .order_by(AlertRow.id)
        )
        return [
            Alert(
                id=str(r.id),
                rig_id=r.rig_id,
                camera_id=r.camera_id,
                kind=AlertKind(r.kind),
                severity=Severity(r.severity),
                summary=r.summary,
                started_at=r.started_at.timestamp(),
                value=r.value,
                threshold=r.threshold,
                unit=r.unit,
                episode_id=r.episode_id,
            )
            for r in rows
        ]
