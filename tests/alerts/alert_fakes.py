"""Test doubles for the alert tests: an injected clock and an in-memory OutboxStore."""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

from service.alerts.delivery import OutboxEntry
from service.alerts.ordering import Pending


class FakeClock:
    """Unix seconds that only move when a test says so."""

    def __init__(self, t: float = 1_765_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt_s: float) -> None:
        self.t += dt_s


@dataclass
class Row:
    entry: OutboxEntry
    state: str = "pending"  # pending | delivered | failed | superseded
    last_error: str = ""
    delivered_at: float | None = None
    leased_until: float | None = None


@dataclass
class InMemoryOutbox:
    """The OutboxStore protocol over a dict; ``commits`` counts units of work."""

    rows: dict[str, Row] = field(default_factory=dict)
    disabled: dict[str, str] = field(default_factory=dict)
    commits: int = 0

    def add(self, entries: Iterable[OutboxEntry]) -> None:
        for e in entries:
            self.rows.setdefault(e.id, Row(entry=e))

    def _free(self, r: Row, now: float) -> bool:
        return r.leased_until is None or r.leased_until <= now

    def pending(self, sink: str, *, now: float) -> Sequence[Pending]:
        if sink in self.disabled:
            return []
        return [
            Pending.of(
                r.entry.id,
                r.entry.event,
                due=r.entry.next_attempt_at <= now,
                leased=not self._free(r, now),
            )
            for r in self.rows.values()
            if r.state == "pending" and r.entry.sink == sink
        ]

    def supersede(self, entry_id: str, *, by: str, now: float) -> bool:
        r = self.rows[entry_id]
        if r.state != "pending" or not self._free(r, now):
            return False
        r.state, r.last_error = "superseded", f"superseded by {by}"
        return True

    def _lease(self, rows: Iterable[Row], now: float, lease_s: float) -> list[OutboxEntry]:
        out = []
        for r in rows:
            if r.state == "pending" and r.entry.next_attempt_at <= now and self._free(r, now):
                r.leased_until = now + lease_s
                out.append(r.entry)
        return out

    def claim(
        self, entry_ids: Sequence[str], *, now: float, lease_s: float
    ) -> Sequence[OutboxEntry]:
        return self._lease((self.rows[i] for i in entry_ids), now, lease_s)

    def claim_unconfigured(
        self, known: Collection[str], *, now: float, limit: int, lease_s: float
    ) -> Sequence[OutboxEntry]:
        rows = [r for r in self.rows.values() if r.entry.sink not in known]
        return self._lease(rows, now, lease_s)[:limit]

    def claim_due(self, *, now: float, limit: int, lease_s: float) -> Sequence[OutboxEntry]:
        """Every due, unclaimed entry regardless of order (what a run that died had taken)."""
        return self._lease(list(self.rows.values()), now, lease_s)[:limit]

    def mark_delivered(self, entry_id: str, *, now: float, attempts: int) -> None:
        r = self.rows[entry_id]
        r.state, r.delivered_at, r.leased_until = "delivered", now, None
        r.entry = dataclasses.replace(r.entry, attempts=attempts)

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
        r = self.rows[entry_id]
        r.entry = dataclasses.replace(r.entry, attempts=attempts, next_attempt_at=next_attempt_at)
        r.last_error, r.leased_until = error, None

    def mark_failed(
        self, entry_id: str, *, now: float, attempts: int, error: str, status: int | None = None
    ) -> None:
        r = self.rows[entry_id]
        r.state, r.last_error, r.leased_until = "failed", error, None
        r.entry = dataclasses.replace(r.entry, attempts=attempts)

    def disable_sink(self, sink: str, *, now: float, reason: str) -> None:
        self.disabled[sink] = reason

    @contextmanager
    def unit_of_work(self) -> Iterator[InMemoryOutbox]:
        yield self
        self.commits += 1

    def state_of(self, entry_id: str) -> str:
        return self.rows[entry_id].state
