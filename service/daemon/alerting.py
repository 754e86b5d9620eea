"""Alert delivery in the daemon: the sinks of the config, one delivery worker per sink, the
Alertmanager re-send, the camera_stale check and the start-up coverage check.

Each sink has a worker of its own (:class:`SinkRunner`, a thread), so a slow or hanging
receiver holds up only its own sink; the sinks' bounded timeouts and each run's time budget
bound how long. The scheduled delivery job only wakes the workers and returns at once, so it
never overruns (APScheduler has nothing to skip, and logs nothing about it); a worker woken
while it runs runs once more when done. An Alertmanager sink's re-send runs on its own worker
too, after its outbox run, so a re-sent state never overtakes an event of that sink. Entries
written before a crash are due again at start (or when their claim's lease ends), so a restart
resumes delivery. On a :class:`~service.daemon.scheduler.ManualScheduler` (tests, an injected
clock) the workers run inline, in the job, in sink order.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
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
from service.daemon.scheduler import JobScheduler, ManualScheduler
from service.storage import Database
from service.storage.outbox import OutboxRepository, alert_readers, outbox_units

log = logging.getLogger("calwatch.alerts")

#: how often the delivery job looks for due entries
DELIVERY_INTERVAL_S = 1.0
#: the camera_stale check runs every half of the shortest ``monitoring.stale_after_s``
STALE_JOB_ID = "calwatch-camera-stale"


@dataclass(slots=True, kw_only=True)
class SinkRunner:
    """One sink's worker: its outbox deliveries (and Alertmanager re-sends), one run at a time.

    ``threaded``: runs go to a thread of this sink's own (started on the first request);
    otherwise :meth:`request` runs them in the caller's thread.
    """

    name: str
    worker: DeliveryWorker
    resend: Callable[[], object] | None = None
    threaded: bool = True
    last_report: RunReport | None = None
    _wake: threading.Event = field(default_factory=threading.Event)
    _stop: threading.Event = field(default_factory=threading.Event)
    _resend_wanted: bool = False
    _thread: threading.Thread | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def request(self, *, resend: bool = False) -> None:
        """Deliver what is due (and re-send, if asked) now, or right after the run in progress."""
        if resend and self.resend is not None:
            self._resend_wanted = True
        if not self.threaded:
            self._run()
            return
        with self._lock:
            if self._stop.is_set():
                return
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._loop, name=f"calwatch-alerts-{self.name}", daemon=True
                )
                self._thread.start()
        self._wake.set()

    def _loop(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stop.is_set():
                return
            self._run()

    def _run(self) -> None:
        try:
            self.last_report = self.worker.run_once()
        except Exception:  # one bad run must not stop the next
            log.exception("alert delivery to sink %s failed", self.name)
        if self._resend_wanted and self.resend is not None:
            self._resend_wanted = False
            try:
                self.resend()
            except Exception:
                log.exception("alertmanager re-send to sink %s failed", self.name)

    def stop(self) -> None:
        """Ask the worker to stop after the run in progress (returns at once)."""
        with self._lock:
            self._stop.set()
            self._wake.set()

    def join(self, timeout_s: float) -> None:
        thread = self._thread
        if thread is not None:
            thread.join(timeout=max(0.0, timeout_s))


@dataclass(slots=True, kw_only=True)
class Alerting:
    """The built alert machinery of one daemon."""

    sinks: dict[str, Sink]
    runners: dict[str, SinkRunner]
    orphans: DeliveryWorker
    client: httpx.Client
    db: Database
    settings: Settings
    clock: Callable[[], float]

    def tick(self) -> None:
        """The delivery job: wake every sink's worker; fail entries of unconfigured sinks."""
        for runner in self.runners.values():
            runner.request()
        self.orphans.run_once()

    def tick_resend(self) -> None:
        """The re-send job: ask each Alertmanager sink's worker for a re-send."""
        for runner in self.runners.values():
            if runner.resend is not None:
                runner.request(resend=True)

    def deliver_now(self) -> RunReport:
        """One delivery run of every sink in this thread, one after another (tools, tests)."""
        out = RunReport()
        for runner in self.runners.values():
            r = runner.worker.run_once()
            for f in ("delivered", "rescheduled", "failed", "returned", "superseded"):
                getattr(out, f).extend(getattr(r, f))
            out.disabled_sinks.extend(r.disabled_sinks)
        return out

    def resend(self) -> dict[str, Outcome]:
        """One Alertmanager re-send of every firing and recently resolved alert (this thread)."""
        return self._resend(self.sinks)

    def _resend(self, sinks: Mapping[str, Sink]) -> dict[str, Outcome]:
        with self.db.read() as uow:
            disabled = set(OutboxRepository(uow.session).disabled_sinks())
        return resend_to_alertmanager(sinks, alert_readers(self.db), self.clock, disabled=disabled)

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

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop every sink's worker (waiting up to ``timeout_s`` in all for runs in progress)."""
        for runner in self.runners.values():
            runner.stop()
        deadline = time.monotonic() + timeout_s
        for runner in self.runners.values():
            runner.join(deadline - time.monotonic())
        self.client.close()


def build_alerting(
    settings: Settings,
    db: Database,
    scheduler: JobScheduler,
    *,
    clock: Callable[[], float],
    transport: httpx.BaseTransport | None = None,
    threaded: bool | None = None,
) -> Alerting:
    """Sinks from ``settings.alerts`` (a wrong entry raises ``InvalidConfig`` naming it), one
    worker per sink, the delivery job and, with an Alertmanager sink, its re-send job, on
    ``scheduler``. ``threaded``: each sink's worker on its own thread (default: unless
    ``scheduler`` is a :class:`~service.daemon.scheduler.ManualScheduler`)."""
    if threaded is None:
        threaded = not isinstance(scheduler, ManualScheduler)
    client = make_client(transport)
    sinks = sinks_from_config(
        [s.model_dump() for s in settings.alerts],
        links=Links(base_url=settings.public_url),
        client=client,
        clock=clock,
    )
    names = frozenset(sinks)
    units = outbox_units(db)
    runners: dict[str, SinkRunner] = {}
    alerting = Alerting(
        sinks=sinks,
        runners=runners,
        orphans=DeliveryWorker(unit_of_work=units, sinks={}, clock=clock, known_sinks=names),
        client=client,
        db=db,
        settings=settings,
        clock=clock,
    )
    for name, sink in sinks.items():
        worker = DeliveryWorker(
            unit_of_work=units,
            sinks={name: sink},
            clock=clock,
            known_sinks=names,
            fail_unconfigured=False,
        )
        resend = None
        if isinstance(sink, AlertmanagerSink):
            resend = functools.partial(alerting._resend, {name: sink})
        runners[name] = SinkRunner(name=name, worker=worker, resend=resend, threaded=threaded)
    scheduler.add_interval(DELIVERY_JOB_ID, alerting.tick, seconds=DELIVERY_INTERVAL_S)
    if settings.rigs:
        every = max(1.0, min(r.monitoring.stale_after_s for r in settings.rigs) / 2.0)
        scheduler.add_interval(STALE_JOB_ID, alerting.check_stale, seconds=every)
    managers = [s for s in sinks.values() if isinstance(s, AlertmanagerSink)]
    if managers:
        every = min(s.resend_interval_s for s in managers)
        scheduler.add_interval(RESEND_JOB_ID, alerting.tick_resend, seconds=every)
    if sinks:
        log.info("alert sinks: %s (one worker each)", ", ".join(sorted(sinks)))
    return alerting
