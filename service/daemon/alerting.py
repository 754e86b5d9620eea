"""Alert delivery in the daemon: the sinks of the config, the delivery job, the Alertmanager
re-send, the camera_stale check and the start-up coverage check.

The delivery worker runs as a scheduler job (one instance, coalescing) in the scheduler's own
threads, with the sinks' bounded timeouts: a slow or hanging receiver costs that job time and
never a request or an analysis. Entries written before a crash are due again at start (or when
their claim's lease ends), so a restart resumes delivery.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime

import httpx

from service.alerts.delivery import (
    DELIVERY_JOB_ID,
    RESEND_JOB_ID,
    DeliveryWorker,
    RunReport,
    resend_to_alertmanager,
)
from service.alerts.episode_alerts import record_calibration_coverage, record_camera_health
from service.alerts.events import Links
from service.alerts.rules import AlertKind
from service.alerts.sinks import AlertmanagerSink, Outcome, Sink, make_client, sinks_from_config
from service.config import Settings
from service.daemon.scheduler import JobScheduler
from service.storage import Database
from service.storage.outbox import OutboxRepository, alert_readers, outbox_units

log = logging.getLogger("calwatch.alerts")

#: how often the delivery job looks for due entries
DELIVERY_INTERVAL_S = 1.0
#: the camera_stale check runs every half of the shortest ``monitoring.stale_after_s``
STALE_JOB_ID = "calwatch-camera-stale"


@dataclass(slots=True, kw_only=True)
class Alerting:
    """The built alert machinery of one daemon."""

    sinks: dict[str, Sink]
    worker: DeliveryWorker
    client: httpx.Client
    db: Database
    settings: Settings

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

    def check_stale(self) -> None:
        """``camera_stale`` for each camera of a rig with an episode recording that sent no
        frame for the rig's ``monitoring.stale_after_s`` (counted from the episode's start if
        later than its last frame), as ``/v1/status`` judges it; it resolves once a frame has
        come within that time. Reads first and writes only a change."""
        for rig in self.settings.rigs:
            after_s = rig.monitoring.stale_after_s
            with self.db.read() as uow:
                now = uow.now()
                last = uow.frames.last_frames(rig.id)
                recording = uow.frames.recording(rig.id)
                known = {
                    a.camera_id
                    for a in uow.alerts.firing(rig.id)
                    if a.kind is AlertKind.CAMERA_STALE
                }
            since_start = min((e.created_at for e in recording), default=None)
            changes: list[tuple[str, bool, datetime | None]] = []
            for cam in rig.cameras:
                seen = last[cam.id][1] if cam.id in last else None
                fresh = seen is not None and (now - seen).total_seconds() <= after_s
                silent_from = max(seen, since_start) if seen and since_start else since_start
                stale = (
                    not fresh
                    and silent_from is not None
                    and (now - silent_from).total_seconds() > after_s
                )
                if stale and cam.id not in known:
                    changes.append((cam.id, True, seen))
                elif fresh and cam.id in known:
                    changes.append((cam.id, False, seen))
            if not changes:
                continue
            with self.db.write() as uow:
                for camera_id, stale, seen in changes:
                    record_camera_health(
                        uow,
                        rig_id=rig.id,
                        camera_id=camera_id,
                        stale=stale,
                        last_frame_at=seen,
                        stale_after_s=after_s,
                        now=uow.now(),
                    )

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
    alerting = Alerting(sinks=sinks, worker=worker, client=client, db=db, settings=settings)
    scheduler.add_interval(DELIVERY_JOB_ID, worker.run_once, seconds=DELIVERY_INTERVAL_S)
    if settings.rigs:
        every = max(1.0, min(r.monitoring.stale_after_s for r in settings.rigs) / 2.0)
        scheduler.add_interval(STALE_JOB_ID, alerting.check_stale, seconds=every)
    managers = [s for s in sinks.values() if isinstance(s, AlertmanagerSink)]
    if managers:
        every = min(s.resend_interval_s for s in managers)
        scheduler.add_interval(RESEND_JOB_ID, alerting.resend, seconds=every)
    if sinks:
        log.info("alert sinks: %s", ", ".join(sorted(sinks)))
    return alerting
