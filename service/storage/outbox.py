"""The alert outbox in SQL: the :class:`service.alerts.OutboxStore` the delivery worker uses.

A repository: it never commits. Writers add an event's entries inside the unit of work that
changes the alert (so the change and its delivery commit together or not at all); the worker
runs each of its steps in a unit of work of its own (:func:`outbox_units`).

Rows are ``alert_outbox`` (one per event and sink, unique on ``(event_id, sink)``), each with
its ``lane`` (``<rig>/<camera>/<kind>``, :func:`service.alerts.ordering.lane_of`), a claim's
``lease_until`` and, for an event a newer one made moot, ``superseded_by``; a 410 disables the
sink in ``alert_sinks``, which also keeps each sink's last error and last delivery. An entry's
id, as the worker sees it, is the row's id as text. On PostgreSQL a claim skips rows another
worker has locked and re-checks that they are still unclaimed, and a supersession touches only
an unclaimed row, so two daemons sharing one database never send the same entry at the same
time nor one lane's events out of order; on SQLite the write lock serialises them.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from sqlalchemy import ColumnElement, and_, func, or_, select, update
from sqlalchemy.orm import Session

from service.alerts.delivery import OutboxEntry
from service.alerts.events import AlertEvent, EventType
from service.alerts.ordering import Ordering, Pending, lane_of, plan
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
                lane=lane_of(e.event.alert),
            )
            self.s.add(row)
            added.append(row)
        self.s.flush()
        return [str(r.id) for r in added]

    # the worker's side (OutboxStore) ------------------------------------------------------------

    def _unfinished(self) -> ColumnElement[bool]:
        return and_(OutboxEvent.delivered_at.is_(None), OutboxEvent.disabled.is_(False))

    def _free(self, now: float) -> ColumnElement[bool]:
        return or_(OutboxEvent.lease_until.is_(None), OutboxEvent.lease_until <= _dt(now))

    def _sink_disabled(self, sink: str) -> bool:
        row = self.s.get(AlertSink, sink)
        return row is not None and row.disabled_at is not None

    def pending(self, sink: str, *, now: float) -> Sequence[Pending]:
        due = and_(self._unfinished(), OutboxEvent.next_attempt_at <= _dt(now), self._free(now))
        any_due = self.s.scalar(
            select(OutboxEvent.id).where(OutboxEvent.sink == sink, due).limit(1)
        )
        if any_due is None or self._sink_disabled(sink):
            return []
        rows = self.s.execute(
            select(
                OutboxEvent.id,
                OutboxEvent.lane,
                OutboxEvent.event_id,
                OutboxEvent.alert_id,
                OutboxEvent.event_type,
                OutboxEvent.next_attempt_at,
                OutboxEvent.lease_until,
            )
            .where(OutboxEvent.sink == sink, self._unfinished())
            .order_by(OutboxEvent.id)
        ).all()
        t = _dt(now)
        out = []
        for r in rows:
            out.append(
                Pending(
                    id=str(r.id),
                    lane=r.lane or self._lane_of_row(r.id),
                    event_id=r.event_id,
                    # an event's id is "<alert id>.firing|resolved" (service.alerts.events)
                    alert_id=r.event_id.rsplit(".", 1)[0],
                    type=EventType(r.event_type),
                    due=r.next_attempt_at <= t,
                    leased=r.lease_until is not None and r.lease_until > t,
                )
            )
        return out

    def _lane_of_row(self, row_id: int) -> str:
        payload = self.s.scalar(select(OutboxEvent.payload).where(OutboxEvent.id == row_id))
        return lane_of(AlertEvent.from_json(payload or {}).alert)

    def supersede(self, entry_id: str, *, by: str, now: float) -> bool:
        result = self.s.execute(
            update(OutboxEvent)
            .where(OutboxEvent.id == int(entry_id), self._unfinished(), self._free(now))
            .values(
                disabled=True,
                superseded_by=by[:64],
                last_error=f"superseded by {by} (a newer state of its alert's lane)"[
                    :MAX_ERROR_CHARS
                ],
            )
            .execution_options(synchronize_session=False)
        )
        self.s.flush()
        return int(getattr(result, "rowcount", 0) or 0) == 1

    def _lease(
        self, where: ColumnElement[bool], *, now: float, limit: int, lease_s: float
    ) -> list[OutboxEntry]:
        rows = self.s.scalars(
            select(OutboxEvent)
            .where(
                where,
                self._unfinished(),
                OutboxEvent.next_attempt_at <= _dt(now),
                self._free(now),
            )
            .order_by(OutboxEvent.id)
            .limit(limit)
            .with_for_update(skip_locked=True)
        ).all()
        lease_until = _dt(now + lease_s)
        for r in rows:
            r.lease_until = lease_until
        self.s.flush()
        return [_entry(r) for r in rows]

    def claim(
        self, entry_ids: Sequence[str], *, now: float, lease_s: float
    ) -> Sequence[OutboxEntry]:
        if not entry_ids:
            return []
        ids = [int(i) for i in entry_ids]
        return self._lease(OutboxEvent.id.in_(ids), now=now, limit=len(ids), lease_s=lease_s)

    def claim_unconfigured(
        self, known: Collection[str], *, now: float, limit: int, lease_s: float
    ) -> Sequence[OutboxEntry]:
        return self._lease(
            OutboxEvent.sink.not_in(sorted(known)), now=now, limit=limit, lease_s=lease_s
        )

    def claim_due(self, *, now: float, limit: int, lease_s: float) -> Sequence[OutboxEntry]:
        """Due heads of every enabled sink's lanes, claimed (what one worker for all sinks
        would take; tests and tools)."""
        sinks = self.s.scalars(
            select(OutboxEvent.sink).where(self._unfinished()).distinct().order_by(OutboxEvent.sink)
        ).all()
        out: list[OutboxEntry] = []
        for sink in sinks:
            heads = [
                lp.ready[0]
                for lp in plan(self.pending(sink, now=now), Ordering.EVENTS)
                if lp.ready and not lp.superseded
            ]
            out += self.claim(heads[: max(0, limit - len(out))], now=now, lease_s=lease_s)
        return out

    def _row(self, entry_id: str) -> OutboxEvent:
        row = self.s.get(OutboxEvent, int(entry_id))
        if row is None:
            raise KeyError(f"no outbox entry {entry_id}")
        return row

    def _sink_row(self, sink: str) -> AlertSink:
        row = self.s.get(AlertSink, sink)
        if row is None:
            self.s.execute(_insert_ignore(self.s, sink))
            row = self.s.get(AlertSink, sink)
            assert row is not None
        return row

    def _note_error(self, sink: str, now: float, error: str, status: int | None) -> None:
        row = self._sink_row(sink)
        row.last_error = error[:MAX_ERROR_CHARS]
        row.last_status = status
        row.last_error_at = _dt(now)

    def mark_delivered(self, entry_id: str, *, now: float, attempts: int) -> None:
        row = self._row(entry_id)
        row.attempts = attempts
        row.delivered_at = row.last_attempt_at = _dt(now)
        row.last_error = None
        row.lease_until = None
        self._sink_row(row.sink).last_delivered_at = _dt(now)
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
            self._note_error(row.sink, now, error, status)
        row.attempts = attempts
        row.next_attempt_at = _dt(next_attempt_at)
        row.last_error = error[:MAX_ERROR_CHARS]
        row.last_status = status
        row.lease_until = None
        self.s.flush()

    def mark_failed(
        self, entry_id: str, *, now: float, attempts: int, error: str, status: int | None = None
    ) -> None:
        row = self._row(entry_id)
        if attempts > row.attempts:
            row.last_attempt_at = _dt(now)
        self._note_error(row.sink, now, error, status)
        row.attempts = attempts
        row.disabled = True
        row.last_error = error[:MAX_ERROR_CHARS]
        row.last_status = status
        row.lease_until = None
        self.s.flush()

    def disable_sink(self, sink: str, *, now: float, reason: str) -> None:
        row = self._sink_row(sink)
        row.disabled_at = _dt(now)
        row.reason = reason[:MAX_ERROR_CHARS]
        self.s.flush()

    # operators --------------------------------------------------------------------------------

    def disabled_sinks(self) -> dict[str, str]:
        """Disabled sinks and why."""
        rows = self.s.scalars(select(AlertSink).where(AlertSink.disabled_at.is_not(None)))
        return {r.name: r.reason or "" for r in rows}

    def sink_states(self, names: Sequence[str]) -> list[SinkState]:
        """What operators see of each named sink: enabled or not, held events, last error."""
        held = dict(
            self.s.execute(
                select(OutboxEvent.sink, func.count(OutboxEvent.id))
                .where(OutboxEvent.sink.in_(list(names)), self._unfinished())
                .group_by(OutboxEvent.sink)
            ).all()
        )
        rows = {
            r.name: r
            for r in self.s.scalars(select(AlertSink).where(AlertSink.name.in_(list(names))))
        }
        out = []
        for name in names:
            r = rows.get(name)
            out.append(
                SinkState(
                    name=name,
                    held=int(held.get(name, 0)),
                    disabled_at=None if r is None else r.disabled_at,
                    disabled_reason=None if r is None else r.reason,
                    last_error=None if r is None else r.last_error,
                    last_status=None if r is None else r.last_status,
                    last_error_at=None if r is None else r.last_error_at,
                    last_delivered_at=None if r is None else r.last_delivered_at,
                )
            )
        return out

    def enable_sink(self, sink: str, *, now: float) -> int:
        """Re-enable a disabled sink: its held entries are due at once (delivered in their
        lanes' order). Returns how many are held; an enabled sink is left as it is."""
        row = self.s.get(AlertSink, sink)
        held = and_(OutboxEvent.sink == sink, self._unfinished())
        if row is None or row.disabled_at is None:
            return int(self.s.scalar(select(func.count(OutboxEvent.id)).where(held)) or 0)
        row.disabled_at = None
        row.reason = None
        result = self.s.execute(
            update(OutboxEvent)
            .where(held)
            .values(next_attempt_at=_dt(now))
            .execution_options(synchronize_session=False)
        )
        self.s.flush()
        return int(getattr(result, "rowcount", 0) or 0)

    def pending_count(self) -> int:
        """Entries still to deliver (for /metrics and the status page)."""
        n = self.s.scalar(select(func.count(OutboxEvent.id)).where(self._unfinished()))
        return int(n or 0)


@dataclass(frozen=True, slots=True, kw_only=True)
class SinkState:
    """One sink as ``GET /v1/alerts/sinks`` shows it (times aware UTC)."""

    name: str
    held: int
    disabled_at: datetime | None
    disabled_reason: str | None
    last_error: str | None
    last_status: int | None
    last_error_at: datetime | None
    last_delivered_at: datetime | None

    @property
    def enabled(self) -> bool:
        return self.disabled_at is None


def _insert_ignore(session: Session, sink: str) -> Any:
    """``INSERT ... ON CONFLICT DO NOTHING`` of a sink's row (two daemons may race to it)."""
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        return pg_insert(AlertSink).values(name=sink).on_conflict_do_nothing()
    from sqlalchemy.dialects.sqlite import insert as sqlite_insert

    return sqlite_insert(AlertSink).values(name=sink).on_conflict_do_nothing()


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
