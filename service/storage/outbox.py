"""The alert outbox in SQL: the :class:`service.alerts.OutboxStore` the delivery worker uses.

A repository: it never commits. Writers add an event's entries inside the unit of work that
changes the alert (so the change and its delivery commit together or not at all); the worker
runs each of its steps in a unit of work of its own (:func:`outbox_units`).

Rows are ``alert_outbox`` (one per event and sink, unique on ``(event_id, sink)``); a 410
disables the sink in ``alert_sinks``. An entry's id, as the worker sees it, is the row's id as
text. On PostgreSQL a claim skips rows another worker has locked, so two daemons sharing one
database never send the same entry at the same time; on SQLite the write lock serialises them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from datetime import UTC, datetime
from typing import TYPE_CHECKING

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from service.alerts.delivery import OutboxEntry
from service.alerts.events import AlertEvent
from service.alerts.rules import Alert, AlertKind, Severity
from service.storage.tables import Alert as AlertRow
from service.storage.tables import AlertSink, OutboxEvent

if TYPE_CHECKING:
    from service.storage.db import Database

#: the longest error text kept per row
MAX_ERROR_CHARS = 2000


def _dt(t_s: float) -> datetime:
    return datetime.fromtimestamp(t_s, UTC)


def _entry(row: OutboxEvent) -> OutboxEntry:
    return OutboxEntry(
        id=str(row.id),
        sink=row.sink,
        event=AlertEvent.from_json(row.payload),
        created_at=row.created_at.timestamp(),
        attempts=row.attempts,
        next_attempt_at=row.next_attempt_at.timestamp(),
    )


class OutboxRepository:
    """``alert_outbox`` and ``alert_sinks``; implements :class:`service.alerts.OutboxStore`."""

    def __init__(self, session: Session) -> None:
        self.s = session

    # writing -----------------------------------------------------------------------------------

    def add(self, entries: Iterable[OutboxEntry]) -> list[str]:
        """Add entries not already there (same event and sink); the ids of the rows added."""
        added: list[OutboxEvent] = []
        for e in entries:
            exists = self.s.scalar(
                select(OutboxEvent.id).where(
                    OutboxEvent.event_id == e.event.id, OutboxEvent.sink == e.sink
                )
            )
            if exists is not None:
                continue
            alert_id = e.event.alert.id
            row = OutboxEvent(
                event_id=e.event.id,
                alert_id=int(alert_id) if alert_id.isdigit() else None,
                sink=e.sink,
                event_type=e.event.type.value,
                payload=e.event.to_json(),
                created_at=_dt(e.created_at),
                attempts=e.attempts,
                next_attempt_at=_dt(e.next_attempt_at),
                disabled=False,
            )
            self.s.add(row)
            added.append(row)
        self.s.flush()
        return [str(r.id) for r in added]

    # the worker's side (OutboxStore) ------------------------------------------------------------

    def claim_due(self, *, now: float, limit: int, lease_s: float) -> Sequence[OutboxEntry]:
        disabled = select(AlertSink.name).where(AlertSink.disabled_at.is_not(None))
        rows = self.s.scalars(
            select(OutboxEvent)
            .where(
                OutboxEvent.delivered_at.is_(None),
                OutboxEvent.disabled.is_(False),
                OutboxEvent.next_attempt_at <= _dt(now),
                OutboxEvent.sink.not_in(disabled),
            )
            .order_by(OutboxEvent.next_attempt_at, OutboxEvent.id)
            .limit(limit)
            .with_for_update(skip_locked=True)
        ).all()
        entries = [_entry(r) for r in rows]
        lease_until = _dt(now + lease_s)
        for r in rows:
            r.next_attempt_at = lease_until
        self.s.flush()
        return entries

    def _row(self, entry_id: str) -> OutboxEvent:
        row = self.s.get(OutboxEvent, int(entry_id))
        if row is None:
            raise KeyError(f"no outbox entry {entry_id}")
        return row

    def mark_delivered(self, entry_id: str, *, now: float, attempts: int) -> None:
        row = self._row(entry_id)
        row.attempts = attempts
        row.delivered_at = row.last_attempt_at = _dt(now)
        row.last_error = None
        self.s.flush()

    def reschedule(
        self,
        entry_id: str,
        *,
        now: float,
        attempts: int,
        next_attempt_at: float,
        error: str,
        status: int | None = None,
    ) -> None:
        row = self._row(entry_id)
        if attempts > row.attempts:
            row.last_attempt_at = _dt(now)
        row.attempts = attempts
        row.next_attempt_at = _dt(next_attempt_at)
        row.last_error = error[:MAX_ERROR_CHARS]
        row.last_status = status
        self.s.flush()

    def mark_failed(
        self, entry_id: str, *, now: float, attempts: int, error: str, status: int | None = None
    ) -> None:
        row = self._row(entry_id)
        if attempts > row.attempts:
            row.last_attempt_at = _dt(now)
        row.attempts = attempts
        row.disabled = True
        row.last_error = error[:MAX_ERROR_CHARS]
        row.last_status = status
        self.s.flush()

    def disable_sink(self, sink: str, *, now: float, reason: str) -> None:
        row = self.s.get(AlertSink, sink)
        if row is None:
            row = AlertSink(name=sink)
            self.s.add(row)
        row.disabled_at = _dt(now)
        row.reason = reason[:MAX_ERROR_CHARS]
        self.s.flush()

    # operators --------------------------------------------------------------------------------

    def disabled_sinks(self) -> dict[str, str]:
        """Disabled sinks and why."""
        rows = self.s.scalars(select(AlertSink).where(AlertSink.disabled_at.is_not(None)))
        return {r.name: r.reason or "" for r in rows}

    def enable_sink(self, sink: str, *, now: float) -> int:
        """Re-enable a sink; its pending entries are due at once. Returns how many are pending."""
        row = self.s.get(AlertSink, sink)
        if row is not None:
            row.disabled_at = None
            row.reason = None
        result = self.s.execute(
            update(OutboxEvent)
            .where(
                OutboxEvent.sink == sink,
                OutboxEvent.delivered_at.is_(None),
                OutboxEvent.disabled.is_(False),
            )
            .values(next_attempt_at=_dt(now))
        )
        self.s.flush()
        return int(getattr(result, "rowcount", 0) or 0)

    def pending_count(self) -> int:
        """Entries still to deliver (for /metrics and the status page)."""
        n = self.s.scalar(
            select(func.count(OutboxEvent.id)).where(
                OutboxEvent.delivered_at.is_(None), OutboxEvent.disabled.is_(False)
            )
        )
        return int(n or 0)


def alert_of(row: AlertRow) -> Alert:
    """An ``alerts`` row as the alerts package's value (its id is the row's id as text)."""
    return Alert(
        id=str(row.id),
        rig_id=row.rig_id,
        camera_id=row.camera_id,
        kind=AlertKind(row.kind),
        severity=Severity(row.severity),
        summary=row.summary,
        started_at=row.started_at.timestamp(),
        value=row.value,
        threshold=row.threshold,
        unit=row.unit,
        episode_id=row.episode_id,
        resolved_at=None if row.resolved_at is None else row.resolved_at.timestamp(),
        clean_episodes=row.clear_episodes,
    )


class AlertStateReader:
    """What the Alertmanager re-send reads (:class:`service.alerts.AlertReader`)."""

    def __init__(self, session: Session) -> None:
        self.s = session

    def firing_alerts(self) -> Sequence[Alert]:
        rows = self.s.scalars(
            select(AlertRow).where(AlertRow.state == "firing").order_by(AlertRow.id)
        )
        return [alert_of(r) for r in rows]

    def resolved_since(self, t: float) -> Sequence[Alert]:
        rows = self.s.scalars(
            select(AlertRow)
            .where(AlertRow.state == "resolved", AlertRow.resolved_at >= _dt(t))
            .order_by(AlertRow.id)
        )
        return [alert_of(r) for r in rows]


def alert_readers(db: Database) -> Callable[[], AbstractContextManager[AlertStateReader]]:
    """Read-only units of work for :func:`service.alerts.resend_to_alertmanager`."""

    @contextmanager
    def unit() -> Iterator[AlertStateReader]:
        with db.read() as uow:
            yield AlertStateReader(uow.session)

    return unit


def outbox_units(db: Database) -> Callable[[], AbstractContextManager[OutboxRepository]]:
    """Units of work for the delivery worker: each yields a repository and commits at its end."""

    @contextmanager
    def unit() -> Iterator[OutboxRepository]:
        with db.write() as uow:
            yield OutboxRepository(uow.session)

    return unit
