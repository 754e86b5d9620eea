"""Alert rows: the firing ones the rules read, the changes they decide, listings and acks.

A repository: it never commits. Values go in and out as :class:`service.alerts.Alert` (its id
is the row's id as text); an alert the rules just made carries a placeholder id until
:meth:`AlertRepository.add` gives it its row's.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.alerts.rules import Alert, AlertState
from service.errors import BadInput, NotFound
from service.storage.outbox import alert_of
from service.storage.tables import Alert as AlertRow


@dataclass(frozen=True, slots=True, kw_only=True)
class AlertRecord:
    """An alert and who acknowledged it (an ack changes no state and sends nothing)."""

    alert: Alert
    acked_at: datetime | None = None
    acked_by: str | None = None

    @property
    def state(self) -> AlertState:
        return self.alert.state


def _dt(t_s: float) -> datetime:
    return datetime.fromtimestamp(t_s, UTC)


def _record(row: AlertRow) -> AlertRecord:
    return AlertRecord(alert=alert_of(row), acked_at=row.acked_at, acked_by=row.acked_by)


def _row_id(alert: Alert) -> int:
    if not alert.id.isdigit():
        raise ValueError(f"alert {alert.id!r} has no row yet; add() it first")
    return int(alert.id)


class AlertRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def firing(self, rig_id: str | None = None) -> list[Alert]:
        """Alerts that fire now (of one rig, or all), oldest first."""
        q = select(AlertRow).where(AlertRow.state == AlertState.FIRING.value)
        if rig_id is not None:
            q = q.where(AlertRow.rig_id == rig_id)
        return [alert_of(r) for r in self.s.scalars(q.order_by(AlertRow.id))]

    def get(self, alert_id: int) -> AlertRecord:
        return _record(self._row(alert_id))

    def list_by(
        self,
        *,
        state: AlertState | None = None,
        rig_id: str | None = None,
        limit: int = 100,
        offset: int = 0,
    ) -> list[AlertRecord]:
        """Newest first, optionally of one state and one rig."""
        q = select(AlertRow)
        if state is not None:
            q = q.where(AlertRow.state == state.value)
        if rig_id is not None:
            q = q.where(AlertRow.rig_id == rig_id)
        rows = self.s.scalars(q.order_by(AlertRow.id.desc()).limit(limit).offset(offset))
        return [_record(r) for r in rows]

    def add(self, alert: Alert) -> Alert:
        """A new row for an alert the rules fired; the alert again, with the row's id."""
        row = AlertRow(rig_id=alert.rig_id, camera_id=alert.camera_id, detail={})
        _write(row, alert)
        self.s.add(row)
        self.s.flush()
        return dataclasses.replace(alert, id=str(row.id))

    def update(self, alert: Alert) -> None:
        """Store what the rules changed of an existing alert (state, value, clean count...)."""
        row = self._row(_row_id(alert))
        if (row.rig_id, row.camera_id, row.kind) != (alert.rig_id, alert.camera_id, alert.kind):
            raise ValueError(f"alert {alert.id} is another rig, camera or kind than its row")
        _write(row, alert)
        self.s.flush()

    def ack(self, alert_id: int, *, by: str, now: datetime) -> AlertRecord:
        """Acknowledge an alert; a second ack keeps the first one's time and name."""
        if not by:
            raise BadInput("an ack needs the name of who acknowledges")
        row = self._row(alert_id)
        if row.acked_at is None:
            row.acked_at = now
            row.acked_by = by[:128]
            self.s.flush()
        return _record(row)

    def _row(self, alert_id: int) -> AlertRow:
        row = self.s.get(AlertRow, alert_id)
        if row is None:
            raise NotFound(
                f"no alert {alert_id}; GET /v1/alerts lists them", details={"alert_id": alert_id}
            )
        return row


def _write(row: AlertRow, a: Alert) -> None:
    row.kind = a.kind.value
    row.state = a.state.value
    row.severity = a.severity.value
    row.summary = a.summary
    row.value = a.value
    row.threshold = a.threshold
    row.unit = a.unit
    row.episode_id = a.episode_id
    row.started_at = _dt(a.started_at)
    row.resolved_at = None if a.resolved_at is None else _dt(a.resolved_at)
    row.clear_episodes = a.clean_episodes
