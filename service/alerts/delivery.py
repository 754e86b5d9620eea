"""The delivery worker: takes due outbox entries, sends them through the sinks, records outcomes.

It runs as a scheduled job, never inside a request or an analysis; the daemon gives each sink
a worker of its own (:mod:`service.daemon.alerting`), so a slow receiver costs its own sink
time and nothing else. Each run plans every lane of the sink (:mod:`service.alerts.ordering`:
per (rig, camera, kind) one event at a time, in order, older moot ones superseded), claims the
lanes' due heads (a lease: a claimed entry whose run dies is due again once the lease ends,
which is how a restart resumes), sends with the sinks' bounded timeouts, and goes on with the
next heads until nothing is due or its time budget is spent, giving the rest back. Storage is
reached through :class:`OutboxStore` inside a unit of work per step, and no transaction is held
open while a request is in flight.

Delivery is at least once: an entry is marked delivered only after its receiver said 2xx, so a
crash between the two resends it, under the same ``webhook-id``.
"""

from __future__ import annotations

import logging
import random
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any, Protocol

from service.alerts.events import AlertEvent
from service.alerts.ordering import Pending, ordering_of, plan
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

    def pending(self, sink: str, *, now: float) -> Sequence[Pending]:
        """Every unfinished entry of ``sink`` (not delivered, failed or superseded), lanes'
        entries in the order they were written; [] when the sink is disabled, and may be []
        when none of its entries is due by ``now``."""

    def supersede(self, entry_id: str, *, by: str, now: float) -> bool:
        """Never send this entry: the newer event ``by`` replaced it. False (and nothing
        changed) if it is no longer unfinished and unclaimed."""

    def claim(
        self, entry_ids: Sequence[str], *, now: float, lease_s: float
    ) -> Sequence[OutboxEntry]:
        """Those of ``entry_ids`` still due by ``now`` and unclaimed, each claimed until
        ``now + lease_s`` so that no other run takes it meanwhile (a lease: a run that dies
        leaves it due again once the lease ends)."""

    def claim_unconfigured(
        self, known: Collection[str], *, now: float, limit: int, lease_s: float
    ) -> Sequence[OutboxEntry]:
        """Up to ``limit`` due, unclaimed entries of sinks not in ``known``, claimed as above."""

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
        """Try again at ``next_attempt_at`` (the claim ends); ``attempts`` so far; ``error``
        (and the HTTP ``status``, if any) of the last failure, which happened at ``now``."""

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
    superseded: list[str] = field(default_factory=list)
    disabled_sinks: list[str] = field(default_factory=list)


@dataclass(slots=True, kw_only=True)
class DeliveryWorker:
    """Delivers due outbox entries of ``sinks``, each sink's lanes in order
    (:mod:`service.alerts.ordering`); :meth:`run_once` is the scheduled job.

    The daemon runs one worker per sink, each on its own thread, so a slow receiver holds up
    only its own sink. ``known_sinks``: every configured sink's name (default: ``sinks``'
    names); entries of any other sink fail with a reason when ``fail_unconfigured``.
    ``time_budget_s``: a run starts no new request after this long; with the sinks' timeouts
    it bounds a run, and ``lease_s`` must exceed that bound (checked). Within a run a lane
    moves on as soon as its head is delivered, so a burst drains in one run.
    """

    unit_of_work: UnitOfWork
    sinks: Mapping[str, Sink]
    clock: Clock
    schedule: RetrySchedule = field(default_factory=RetrySchedule)
    rng: random.Random = field(default_factory=random.Random)
    batch_size: int = 20
    time_budget_s: float = 30.0
    lease_s: float = 300.0
    known_sinks: frozenset[str] | None = None
    fail_unconfigured: bool = True

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        if self.lease_s <= 2 * self.time_budget_s:
            raise ValueError("lease_s must exceed twice time_budget_s (a run may overrun it)")

    def run_once(self) -> RunReport:
        report = RunReport()
        started = self.clock()
        for name, sink in self.sinks.items():
            self._run_sink(name, sink, started, report)
        if self.fail_unconfigured:
            known = self.known_sinks if self.known_sinks is not None else frozenset(self.sinks)
            with self.unit_of_work() as store:
                orphans = list(
                    store.claim_unconfigured(
                        known, now=self.clock(), limit=self.batch_size, lease_s=self.lease_s
                    )
                )
            for entry in orphans:
                self._finish_failed(
                    entry, self.clock(), f"no sink named {entry.sink!r} is configured", report
                )
        return report

    def _claim(self, name: str, sink: Sink, report: RunReport) -> list[list[OutboxEntry]]:
        """Each lane's due entries in order (a prefix of each, up to ``batch_size`` in all)."""
        now = self.clock()
        with self.unit_of_work() as store:
            lanes: list[list[str]] = []
            room = self.batch_size
            for lp in plan(store.pending(name, now=now), ordering_of(sink)):
                took = True
                for s in lp.superseded:
                    if store.supersede(s.id, by=s.by, now=now):
                        report.superseded.append(s.id)
                    else:
                        took = False
                if took and lp.ready and room > 0:
                    lanes.append(list(lp.ready[:room]))
                    room -= len(lanes[-1])
            wanted = [i for lane in lanes for i in lane]
            claimed = {e.id: e for e in store.claim(wanted, now=now, lease_s=self.lease_s)}
        out: list[list[OutboxEntry]] = []
        for lane in lanes:
            got: list[OutboxEntry] = []
            for i in lane:
                if i not in claimed:
                    break  # another run took it: the rest of this lane must wait for it
                got.append(claimed.pop(i))
            if got:
                out.append(got)
        for e in claimed.values():  # claimed after a gap: not this run's to send
            self._give_back(e, now, report, why="an earlier event of its lane is elsewhere")
        return out

    def _run_sink(self, name: str, sink: Sink, started: float, report: RunReport) -> None:
        while self.clock() - started < self.time_budget_s:
            lanes = self._claim(name, sink, report)
            if not lanes:
                return
            moved = False
            for lane in lanes:
                blocked = False
                for entry in lane:
                    now = self.clock()
                    if blocked:
                        self._give_back(
                            entry, now, report, why="an earlier event of its lane waits"
                        )
                        continue
                    if name in report.disabled_sinks:
                        # held, not dropped: it goes out if an operator re-enables the sink
                        self._give_back(entry, now, report, why="its sink is disabled (410 Gone)")
                        continue
                    if now - started >= self.time_budget_s:
                        self._give_back(entry, now, report, why="the run's time budget was spent")
                        continue
                    finished = self._record(entry, self._attempt(sink, entry), report)
                    moved |= finished
                    blocked = not finished
            if not moved or name in report.disabled_sinks:
                return

    def _attempt(self, sink: Sink, entry: OutboxEntry) -> Outcome:
        try:
            return sink.deliver(entry.event)
        except Exception as e:  # a sink bug must not stop the others
            log.exception("alert sink %s raised on %s", sink.name, entry.id)
            return Outcome(kind=OutcomeKind.RETRY, detail=f"sink raised {type(e).__name__}: {e}")

    def _record(self, entry: OutboxEntry, outcome: Outcome, report: RunReport) -> bool:
        """Store the outcome; True if the entry is finished (its lane may move on)."""
        now = self.clock()
        attempts = entry.attempts + 1
        if outcome.kind is OutcomeKind.DELIVERED:
            with self.unit_of_work() as store:
                store.mark_delivered(entry.id, now=now, attempts=attempts)
            report.delivered.append(entry.id)
            return True
        if outcome.kind is OutcomeKind.GONE:
            log.error(
                "alert sink %s answered 410 Gone; it is disabled, its events held, until "
                "re-enabled (POST /v1/alerts/sinks/%s/enable): %s",
                entry.sink,
                entry.sink,
                outcome.detail,
            )
            with self.unit_of_work() as store:
                store.disable_sink(entry.sink, now=now, reason=outcome.detail)
                # held with the others: a re-enabled sink gets it first, in its lane's order
                store.reschedule(
                    entry.id,
                    now=now,
                    attempts=attempts,
                    next_attempt_at=now,
                    error=outcome.detail,
                    status=outcome.status,
                )
            report.disabled_sinks.append(entry.sink)
            report.returned.append(entry.id)
            return False
        if outcome.kind is OutcomeKind.PERMANENT:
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
            return True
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
            return True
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
        return False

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


def latest_states(firing: Sequence[Alert], resolved: Sequence[Alert]) -> list[Alert]:
    """The resolved alerts worth re-sending beside ``firing``: the newest of each label set
    (rig, camera, kind, severity) that no firing alert holds. Alertmanager keeps one alert per
    label set, so a re-sent older resolved one would end the newer firing one."""
    held = {_labels(a) for a in firing}
    newest: dict[tuple[str, str | None, str, str], Alert] = {}
    for a in resolved:
        key = _labels(a)
        if key in held:
            continue
        if key not in newest or (a.resolved_at or 0.0) >= (newest[key].resolved_at or 0.0):
            newest[key] = a
    return sorted(newest.values(), key=lambda a: (a.resolved_at or 0.0, a.id))


def _labels(a: Alert) -> tuple[str, str | None, str, str]:
    return (a.rig_id, a.camera_id, a.kind.value, a.severity.value)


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
        resolved = latest_states(firing, list(r.resolved_since(now - RESOLVED_RESEND_S)))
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
