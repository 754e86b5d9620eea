"""Test doubles for the alert tests: an injected clock and an in-memory OutboxStore."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

from service.alerts.delivery import OutboxEntry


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
    state: str = "pending"  # pending | delivered | failed
    last_error: str = ""
    delivered_at: float | None = None


@dataclass
class InMemoryOutbox:
    """The OutboxStore protocol over a dict; ``commits`` counts units of work."""

    rows: dict[str, Row] = field(default_factory=dict)
    disabled: dict[str, str] = field(default_factory=dict)
    commits: int = 0

    def add(self, entries: Iterable[OutboxEntry]) -> None:
        for e in entries:
            self.rows.setdefault(e.id, Row(entry=e))

    def claim_due(self, *, now: float, limit: int, lease_s: float) -> Sequence[OutboxEntry]:
        due = sorted(
            (
                r
                for r in self.rows.values()
                if r.state == "pending"
                and r.entry.next_attempt_at <= now
                and r.entry.sink not in self.disabled
            ),
            key=lambda r: (r.entry.next_attempt_at, r.entry.created_at, r.entry.id),
        )[:limit]
        out = []
        for r in due:
            out.append(r.entry)
            r.entry = dataclasses.replace(r.entry, next_attempt_at=now + lease_s)
        return out

    def mark_delivered(self, entry_id: str, *, now: float, attempts: int) -> None:
        r = self.rows[entry_id]
        r.state, r.delivered_at = "delivered", now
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
        r.last_error = error

    def mark_failed(
        self, entry_id: str, *, now: float, attempts: int, error: str, status: int | None = None
    ) -> None:
        r = self.rows[entry_id]
        r.state, r.last_error = "failed", error
        r.entry = dataclasses.replace(r.entry, attempts=attempts)

    def disable_sink(self, sink: str, *, now: float, reason: str) -> None:
        self.disabled[sink] = reason

    @contextmanager
    def unit_of_work(self) -> Iterator[InMemoryOutbox]:
        yield self
        self.commits += 1

    def state_of(self, entry_id: str) -> str:
        return self.rows[entry_id].state
