"""Finding 6 of issue 14: sinks are independent (one worker per sink, each on its own thread):
a receiver that hangs holds up only its own sink, and the scheduler never logs skipped runs."""

from __future__ import annotations

import base64
import logging
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from service.alerts.delivery import DELIVERY_JOB_ID
from service.alerts.episode_alerts import record_episode_alerts
from service.alerts.rules import MetricResult
from service.config import AlertSinkConfig, Settings, load_settings
from service.daemon.alerting import Alerting, build_alerting
from service.daemon.composition import open_database
from service.daemon.scheduler import BackgroundJobScheduler, ManualScheduler
from service.storage import Database

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
SECRET = "whsec_" + base64.b64encode(bytes(range(80, 112))).decode()
#: how long a test waits for a thread to do what it must (never slept: waited on an event)
WAIT_S = 10.0


class Lines(logging.Handler):
    """Collects the log sink's event lines; ``seen`` is set at the first one."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.lines: list[str] = []
        self.seen = threading.Event()

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if '"event_id"' in msg:
            self.lines.append(msg)
            self.seen.set()


class SlowReceiver:
    """A webhook receiver that holds every request until ``release`` is set."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()
        self.answered = threading.Event()
        self.calls = 0

    def __call__(self, req: httpx.Request) -> httpx.Response:
        self.calls += 1
        self.entered.set()
        self.release.wait(WAIT_S)
        self.answered.set()
        return httpx.Response(200)


def settings_with_sinks(db_url: str) -> Settings:
    return load_settings(EXAMPLE, {}).model_copy(
        update={
            "database_url": db_url,
            # the slow one first: one worker for both would take it first and hold the log back
            "alerts": [
                AlertSinkConfig(kind="webhook", name="slow", url="http://rx/hook", secret=SECRET),
                AlertSinkConfig(kind="log"),
            ],
        }
    )


def flag(db: Database) -> None:
    with db.write() as uow:
        record_episode_alerts(
            uow,
            rig_id="arm-1",
            episode_id="ep-1",
            metrics=[
                MetricResult(
                    camera_id="overhead",
                    kind="fixed_tag_drift_mm",
                    value=3.0,
                    unit="mm",
                    threshold=2.0,
                    flagged=True,
                )
            ],
            now=uow.now(),
        )


@pytest.fixture
def lines() -> Iterator[Lines]:
    handler = Lines()
    logger = logging.getLogger("calwatch.alerts")
    old = logger.level
    logger.setLevel(logging.INFO)
    logger.addHandler(handler)
    try:
        yield handler
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old)


def test_a_hanging_sink_does_not_hold_the_log_sink_back(tmp_path: Path, lines: Lines) -> None:
    rx = SlowReceiver()
    settings = settings_with_sinks(f"sqlite:///{tmp_path}/cw.db")
    clock = time.time
    db = open_database(settings, clock=clock)
    sched = ManualScheduler(clock)
    alerting: Alerting = build_alerting(
        settings, db, sched, clock=clock, transport=httpx.MockTransport(rx), threaded=True
    )
    try:
        flag(db)
        t = time.perf_counter()
        alerting.tick()  # the delivery job: wakes both workers and returns
        tick_s = time.perf_counter() - t
        assert rx.entered.wait(WAIT_S), "the slow sink's worker never called its receiver"
        assert lines.seen.wait(WAIT_S), "the log sink delivered nothing while the other hung"
        assert not rx.answered.is_set()  # the log line came while the webhook still hung
        assert tick_s < 0.5, tick_s
        alerting.tick()  # woken again while busy: no second request in flight, no error
        assert rx.calls == 1
        rx.release.set()
        deadline = time.monotonic() + WAIT_S
        while True:
            with db.read() as uow:
                if uow.outbox.pending_count() == 0:
                    break
            assert time.monotonic() < deadline, "the slow sink's event was never delivered"
            threading.Event().wait(0.02)
        assert len(lines.lines) == 1 and rx.calls == 1
    finally:
        rx.release.set()
        alerting.close()
        db.dispose()


def test_on_the_real_scheduler_a_hanging_sink_logs_no_skipped_runs(
    tmp_path: Path, lines: Lines, caplog: pytest.LogCaptureFixture
) -> None:
    """APScheduler's "maximum number of running instances" came every second while one
    delivery run hung; the job now only wakes the workers. (Wall clock: the job's 1 s period.)"""
    rx = SlowReceiver()
    settings = settings_with_sinks(f"sqlite:///{tmp_path}/cw.db")
    db = open_database(settings, clock=time.time)
    sched = BackgroundJobScheduler()
    alerting = build_alerting(
        settings, db, sched, clock=time.time, transport=httpx.MockTransport(rx)
    )
    try:
        assert DELIVERY_JOB_ID in sched.job_ids()
        flag(db)
        with caplog.at_level(logging.WARNING, logger="apscheduler"):
            sched.start()
            assert rx.entered.wait(WAIT_S) and lines.seen.wait(WAIT_S)
            # three more periods of the job while the webhook hangs
            threading.Event().wait(3.2)
            assert not rx.answered.is_set()
        skipped = [r for r in caplog.records if "maximum number of running instances" in r.message]
        assert skipped == []
    finally:
        rx.release.set()
        sched.shutdown()
        alerting.close()
        db.dispose()
