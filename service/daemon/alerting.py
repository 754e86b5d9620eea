"""Alert delivery in the daemon: the sinks of the config, the delivery job, the Alertmanager
re-send, and the start-up coverage check.

The delivery worker runs as a scheduler job (one instance, coalescing) in the scheduler's own
threads, with the sinks' bounded timeouts: a slow or hanging receiver costs that job time and
never a request or an analysis. Entries written before a crash are due again at start (or when
their claim's lease ends), so a restart resumes delivery.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import httpx

from service.alerts.delivery import (
    DELIVERY_JOB_ID,
    RESEND_JOB_ID,
    DeliveryWorker,
    RunReport,
    resend_to_alertmanager,
)
from service.alerts.episode_alerts import record_calibration_coverage
from service.alerts.events import Links
from service.alerts.sinks import AlertmanagerSink, Outcome, Sink, make_client, sinks_from_config
from service.config import Settings
from service.daemon.scheduler import JobScheduler
from service.storage import Database
from service.storage.outbox import OutboxRepository, alert_readers, outbox_units

log = logging.getLogger("calwatch.alerts")

#: how often the delivery job looks for due entries
DELIVERY_INTERVAL_S = 1.0


@dataclass(slots=True, kw_only=True)
class Alerting:
    """The built alert machinery of one daemon."""

    sinks: dict[str, Sink]
    worker: DeliveryWorker
    client: httpx.Client
    db: Database

    def deliver_now(self) -> RunReport:
        """One delivery run (what the scheduled job does)."""
        return self.worker.run_once()

    def resend(self) -> dict[str, Outcome]:
        """One Alertmanager re-send of every firing and recently resolved alert."""
        with self.db.read() as uow:
            disabled = set(OutboxRepository(uow.session).disabled_sinks())
        return resend_to_alertmanager(
            self.sinks, alert_readers(self.db), self.worker.clock, disabled=disabled
        )

    def check_coverage(self, rig_ids: list[str]) -> None:
        """``calibration_missing`` for cameras the active version of each rig lacks."""
        for rig_id in rig_ids:
            with self.db.write() as uow:
                record_calibration_coverage(uow, rig_id=rig_id, now=uow.now())

    def close(self) -> None:
        self.client.close()


def build_alerting(
    settings: Settings,
    db: Database,
    scheduler: JobScheduler,
    *,
    clock: Callable[[], float],
    transport: httpx.BaseTransport | None = None,
) -> Alerting:
    """Sinks from ``settings.alerts`` (a wrong entry raises ``InvalidConfig`` naming it), the
    delivery job and, with an Alertmanager sink, its re-send job, on ``scheduler``."""
    client = make_client(transport)
    sinks = sinks_from_config(
        [s.model_dump() for s in settings.alerts],
        links=Links(base_url=settings.public_url),
        client=client,
        clock=clock,
    )
    worker = DeliveryWorker(unit_of_work=outbox_units(db), sinks=sinks, clock=clock)
    alerting = Alerting(sinks=sinks, worker=worker, client=client, db=db)
    scheduler.add_interval(DELIVERY_JOB_ID, worker.run_once, seconds=DELIVERY_INTERVAL_S)
    managers = [s for s in sinks.values() if isinstance(s, AlertmanagerSink)]
    if managers:
        every = min(s.resend_interval_s for s in managers)
        scheduler.add_interval(RESEND_JOB_ID, alerting.resend, seconds=every)
    if sinks:
        log.info("alert sinks: %s", ", ".join(sorted(sinks)))
    return alerting
