"""The delivery worker: takes due outbox entries, sends them through the sinks, records outcomes.

It runs as its own scheduled job (one instance, coalescing; see :func:`install`), never inside
a request or an analysis, so a slow receiver costs this job time and nothing else. Each run
claims a batch (a lease: a claimed entry whose run dies is due again once the lease ends, which
is how a restart resumes), sends with the sinks' bounded timeouts and stops sending once its
time budget is spent, giving the rest back. Storage is reached through :class:`OutboxStore`
inside a unit of work per step, and no transaction is held open while a request is in flight.

Delivery is at least once: an entry is marked delivered only after its receiver said 2xx, so a
crash between the two resends it, under the same ``webhook-id``.
"""

from __future__ import annotations

import logging
import random
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any, Protocol

from service.alerts.events import AlertEvent
from service.alerts.rules import Alert
from service.alerts.schedule import RetrySchedule
from service.alerts.sinks import AlertmanagerSink, Clock, Outcome, OutcomeKind, Sink

log = logging.getLogger("calwatch.alerts")


@dataclass(frozen=True, slots=True, kw_only=True)
class OutboxEntry:
    """One event to deliver to one sink. ``attempts``: attempts made so far."""

    id: str
    sink: str
    event: AlertEvent
    created_at: float
    attempts: int = 0
    next_attempt_at: float = 0.0


def entries_for(
    events: Iterable[AlertEvent], sinks: Iterable[str], now: float
) -> list[OutboxEntry]:
    """The outbox rows of some events, one per (event, sink), due at once.

    The entry id is ``<event id>:<sink>``: writing the same change twice makes the same rows.
    """
    names = sorted(set(sinks))
    return [
        OutboxEntry(
            id=f"{e.id}:{s}", sink=s, event=e, created_at=now, attempts=0, next_attempt_at=now
        )
        for e in events
        for s in names
    ]


class OutboxStore(Protocol):
    """The outbox as the worker sees it (a repository: it never commits)."""

    def claim_due(self, *, now: float, limit: int, lease_s: float) -> Sequence[OutboxEntry]:
        """Up to ``limit`` pending entries due by ``now`` of sinks not disabled, oldest first,
        each made due again at ``now + lease_s`` so that no other run takes it meanwhile."""

    def mark_delivered(self, entry_id: str, *, now: float, attempts: int) -> None:
        """The receiver accepted it: it is never sent again."""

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
        """Try again at ``next_attempt_at``; ``attempts`` so far; ``error`` (and the HTTP
        ``status``, if any) of the last failure, which happened at ``now``."""

    def mark_failed(
        self, entry_id: str, *, now: float, attempts: int, error: str, status: int | None = None
    ) -> None:
        """It will never be delivered (refused, expired, or its sink is gone)."""

    def disable_sink(self, sink: str, *, now: float, reason: str) -> None:
        """The sink is gone: claim nothing more for it until an operator re-enables it."""


UnitOfWork = Callable[[], AbstractContextManager[OutboxStore]]


@dataclass(slots=True, kw_only=True)
class RunReport:
    """What one run did: entry ids by outcome, and ``returned`` ones left for the next run."""

    delivered: list[str] = field(default_factory=list)
    rescheduled: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    returned: list[str] = field(default_factory=list)
    disabled_sinks: list[str] = field(default_factory=list)


@dataclass(slots=True, kw_only=True)
class DeliveryWorker:
    """Delivers due outbox entries; :meth:`run_once` is the scheduled job.

    ``time_budget_s``: a run starts no new request after this long; with the sinks' timeouts
    it bounds a run, and ``lease_s`` must exceed that bound (checked).
    """

    unit_of_work: UnitOfWork
    sinks: Mapping[str, Sink]
    clock: Clock
    schedule: RetrySchedule = field(default_factory=RetrySchedule)
    rng: random.Random = field(default_factory=random.Random)
    batch_size: int = 20
    time_budget_s: float = 30.0
    lease_s: float = 300.0

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        if self.lease_s <= 2 * self.time_budget_s:
            raise ValueError("lease_s must exceed twice time_budget_s (a run may overrun it)")

    def run_once(self) -> RunReport:
        report = RunReport()
        started = self.clock()
        with self.unit_of_work() as store:
            entries = list(
                store.claim_due(now=started, limit=self.batch_size, lease_s=self.lease_s)
            )
        gone: set[str] = set()
        for entry in entries:
            now = self.clock()
            sink = self.sinks.get(entry.sink)
            if entry.sink in gone:
                # held, not dropped: it goes out if an operator re-enables the sink
                self._give_back(entry, now, report, why="its sink is disabled (410 Gone)")
                continue
            if sink is None:
                self._finish_failed(
                    entry, now, f"no sink named {entry.sink!r} is configured", report
                )
                continue
            if now - started >= self.time_budget_s:
                self._give_back(entry, now, report, why="the run's time budget was spent")
                continue
            outcome = self._attempt(sink, entry)
            self._record(entry, outcome, report, gone)
        return report

    def _attempt(self, sink: Sink, entry: OutboxEntry) -> Outcome:
        try:
            return sink.deliver(entry.event)
        except Exception as e:  # a sink bug must not stop the others
            log.exception("alert sink %s raised on %s", sink.name, entry.id)
            return Outcome(kind=OutcomeKind.RETRY, detail=f"sink raised {type(e).__name__}: {e}")

    def _record(
        self, entry: OutboxEntry, outcome: Outcome, report: RunReport, gone: set[str]
    ) -> None:
        now = self.clock()
        attempts = entry.attempts + 1
        if outcome.kind is OutcomeKind.DELIVERED:
            with self.unit_of_work() as store:
                store.mark_delivered(entry.id, now=now, attempts=attempts)
            report.delivered.append(entry.id)
        elif outcome.kind is OutcomeKind.GONE:
            log.error(
                "alert sink %s answered 410 Gone; it is disabled until re-enabled (%s)",
                entry.sink,
                outcome.detail,
            )
            with self.unit_of_work() as store:
                store.disable_sink(entry.sink, now=now, reason=outcome.detail)
                store.mark_failed(
                    entry.id,
                    now=now,
                    attempts=attempts,
                    error=outcome.detail,
                    status=outcome.status,
                )
            gone.add(entry.sink)
            report.disabled_sinks.append(entry.sink)
            report.failed.append(entry.id)
        elif outcome.kind is OutcomeKind.PERMANENT:
            log.error("alert %s refused by sink %s: %s", entry.event.id, entry.sink, outcome.detail)
            with self.unit_of_work() as store:
                store.mark_failed(
                    entry.id,
                    now=now,
                    attempts=attempts,
                    error=outcome.detail,
                    status=outcome.status,
                )
            report.failed.append(entry.id)
        else:
            at = self.schedule.next_attempt_at(
                created_at=entry.created_at,
                attempts=attempts,
                now=now,
                retry_after_s=outcome.retry_after_s,
                rng=self.rng,
            )
            if at is None:
                why = f"gave up after {attempts} attempts: {outcome.detail}"
                log.error("alert %s to sink %s %s", entry.event.id, entry.sink, why)
                with self.unit_of_work() as store:
                    store.mark_failed(
                        entry.id, now=now, attempts=attempts, error=why, status=outcome.status
                    )
                report.failed.append(entry.id)
            else:
                with self.unit_of_work() as store:
                    store.reschedule(
                        entry.id,
                        now=now,
                        attempts=attempts,
                        next_attempt_at=at,
                        error=outcome.detail,
                        status=outcome.status,
                    )
                report.rescheduled.append(entry.id)

    def _finish_failed(self, entry: OutboxEntry, now: float, why: str, report: RunReport) -> None:
        log.error("alert %s to sink %s dropped: %s", entry.event.id, entry.sink, why)
        with self.unit_of_work() as store:
            store.mark_failed(entry.id, now=now, attempts=entry.attempts, error=why)
        report.failed.append(entry.id)

    def _give_back(self, entry: OutboxEntry, now: float, report: RunReport, *, why: str) -> None:
        with self.unit_of_work() as store:
            store.reschedule(
                entry.id,
                now=now,
                attempts=entry.attempts,
                next_attempt_at=now,
                error=f"not attempted: {why}",
            )
        report.returned.append(entry.id)


class AlertReader(Protocol):
    """The alerts Alertmanager must keep hearing of."""

    def firing_alerts(self) -> Sequence[Alert]:
        """Every alert that fires now."""

    def resolved_since(self, t: float) -> Sequence[Alert]:
        """Alerts resolved at or after ``t``."""


#: Alertmanager's clients re-send resolved alerts this long (its docs: "up to 5 minutes").
RESOLVED_RESEND_S = 300.0


def resend_to_alertmanager(
    sinks: Mapping[str, Sink],
    reader: Callable[[], AbstractContextManager[AlertReader]],
    clock: Clock,
    disabled: Iterable[str] = (),
) -> dict[str, Outcome]:
    """The periodic re-send Alertmanager expects: every firing and recently resolved alert.

    A failure is only logged: the next period sends the whole state again.
    """
    targets = [
        s for s in sinks.values() if isinstance(s, AlertmanagerSink) and s.name not in set(disabled)
    ]
    if not targets:
        return {}
    now = clock()
    with reader() as r:
        firing = list(r.firing_alerts())
        resolved = list(r.resolved_since(now - RESOLVED_RESEND_S))
    out: dict[str, Outcome] = {}
    for sink in targets:
        outcome = sink.resend(firing, resolved)
        if outcome.kind is not OutcomeKind.DELIVERED:
            log.warning("re-send to alertmanager %s: %s", sink.name, outcome.detail)
        out[sink.name] = outcome
    return out


DELIVERY_JOB_ID = "calwatch-alert-delivery"
RESEND_JOB_ID = "calwatch-alertmanager-resend"


def install(
    scheduler: Any,
    worker: DeliveryWorker,
    *,
    interval_s: float = 1.0,
    resend: Callable[[], object] | None = None,
    resend_interval_s: float = 60.0,
) -> None:
    """Add the delivery job (and the Alertmanager re-send) to an APScheduler 3 scheduler.

    One instance at a time, missed runs coalesced: a run that overruns delays the next one and
    never stacks. The scheduler runs jobs in its own threads, apart from ingest and analysis.
    """
    scheduler.add_job(
        worker.run_once,
        "interval",
        seconds=interval_s,
        id=DELIVERY_JOB_ID,
        max_instances=1,
        coalesce=True,
        replace_existing=True,
    )
    if resend is not None:
        scheduler.add_job(
            resend,
            "interval",
            seconds=resend_interval_s,
            id=RESEND_JOB_ID,
            max_instances=1,
            coalesce=True,
            replace_existing=True,
        )
