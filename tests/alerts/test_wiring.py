"""Alerts recorded in the transaction of their cause (service.alerts.episode_alerts), on SQLite
and PostgreSQL: rows, outbox entries per sink, the activation hook, rig events."""

from __future__ import annotations

import base64
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
import pytest
import standardwebhooks
import yaml
from sqlalchemy import func, select

from service.alerts.episode_alerts import (
    record_calibration_coverage,
    record_camera_health,
    record_episode_alerts,
    record_recalibration_failed,
    record_recalibration_succeeded,
)
from service.alerts.events import AlertEvent, EventType
from service.alerts.policy import AlertPolicy
from service.alerts.rules import AlertKind, AlertState, MetricResult, RuleConfig, Severity
from service.config import AlertSinkConfig, load_settings, nominal_cameras
from service.daemon import rig_record
from service.errors import NotFound
from service.storage import Database, upgrade
from service.storage.tables import OutboxEvent

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
RIG = "arm-1"
CLEAR_AFTER = 3


class Clock:
    def __init__(self, t: float = 1_765_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt_s: float) -> None:
        self.t += dt_s


@pytest.fixture
def db(db_url: str) -> Iterator[Database]:
    policy = AlertPolicy(
        sinks=("wh", "log"), rules={RIG: RuleConfig(clear_after_episodes=CLEAR_AFTER)}
    )
    d = Database(db_url, clock=Clock(), alerting=policy)
    upgrade(d.engine)
    rig = load_settings(EXAMPLE, {}).rigs[0]
    with d.write() as uow:
        uow.rigs.sync([rig_record(rig)], now=uow.now())
    try:
        yield d
    finally:
        d.dispose()


def drift(value_mm: float, camera: str = "overhead") -> MetricResult:
    return MetricResult(
        camera_id=camera,
        kind="fixed_tag_drift_mm",
        value=value_mm,
        unit="mm",
        threshold=2.0,
        flagged=value_mm > 2.0,
    )


def analyse(db: Database, episode: str, *metrics: MetricResult) -> list[AlertEvent]:
    clock = db.clock
    assert isinstance(clock, Clock)
    clock.advance(60.0)
    with db.write() as uow:
        return record_episode_alerts(
            uow, rig_id=RIG, episode_id=episode, metrics=list(metrics), now=uow.now()
        )


def outbox_rows(db: Database) -> list[tuple[str, str]]:
    """(event_id, sink) of every outbox row, in order."""
    with db.read() as uow:
        rows = uow.session.scalars(select(OutboxEvent).order_by(OutboxEvent.id))
        return [(r.event_id, r.sink) for r in rows]


def test_100_flagged_episodes_fire_once_and_resolve_once(db: Database) -> None:
    events: list[AlertEvent] = []
    for i in range(100):
        events += analyse(db, f"ep-{i}", drift(2.6 + 0.01 * i))
    assert [e.type for e in events] == [EventType.FIRING]
    fired = events[0].alert
    assert fired.id.isdigit()  # the row's id, not the rules' placeholder
    assert events[0].id == f"{fired.id}.firing"
    with db.read() as uow:
        (firing,) = uow.alerts.firing(RIG)
    assert firing.id == fired.id and firing.episode_id == "ep-99"
    assert firing.value == pytest.approx(2.6 + 0.99)
    for i in range(CLEAR_AFTER - 1):
        assert analyse(db, f"clean-{i}", drift(0.4)) == []
    (resolved,) = analyse(db, "clean-last", drift(0.4))
    assert resolved.type is EventType.RESOLVED and resolved.alert.id == fired.id
    with db.read() as uow:
        assert uow.alerts.firing(RIG) == []
        (rec,) = uow.alerts.list_by(state=AlertState.RESOLVED, rig_id=RIG)
    assert rec.alert.clean_episodes == CLEAR_AFTER
    assert outbox_rows(db) == [
        (f"{fired.id}.firing", "log"),
        (f"{fired.id}.firing", "wh"),
        (f"{fired.id}.resolved", "log"),
        (f"{fired.id}.resolved", "wh"),
    ]
    # a new flag afterwards is a new alert (a new row, a new webhook-id)
    (again,) = analyse(db, "ep-again", drift(3.0))
    assert again.type is EventType.FIRING and again.alert.id != fired.id


def test_a_flag_between_clean_episodes_restarts_the_count(db: Database) -> None:
    analyse(db, "e0", drift(5.0))
    for i in range(CLEAR_AFTER - 1):
        analyse(db, f"c{i}", drift(0.1))
    assert analyse(db, "flag", drift(2.5)) == []  # renewed, not re-fired
    for i in range(CLEAR_AFTER - 1):
        assert analyse(db, f"d{i}", drift(0.1)) == []
    (ev,) = analyse(db, "d-last", drift(0.1))
    assert ev.type is EventType.RESOLVED
    assert ev.alert.severity is Severity.CRITICAL  # 5.0 mm is 2.5x the threshold; never lowered


def test_a_failed_analysis_leaves_no_alert_and_no_outbox_entry(db: Database) -> None:
    with pytest.raises(RuntimeError), db.write() as uow:
        record_episode_alerts(uow, rig_id=RIG, episode_id="e", metrics=[drift(9.0)], now=uow.now())
        raise RuntimeError("the analysis transaction fails after recording")
    with db.read() as uow:
        assert uow.alerts.firing(RIG) == []
        assert uow.outbox.pending_count() == 0


def test_unknown_rig_and_naive_time_are_refused(db: Database) -> None:
    with pytest.raises(NotFound), db.write() as uow:
        record_episode_alerts(uow, rig_id="nope", episode_id="e", metrics=[], now=uow.now())
    with pytest.raises(ValueError, match="aware"), db.write() as uow:
        record_episode_alerts(uow, rig_id=RIG, episode_id="e", metrics=[], now=datetime(2026, 1, 1))


def test_activation_resolves_drift_in_its_transaction(db: Database) -> None:
    rig = load_settings(EXAMPLE, {}).rigs[0]
    analyse(db, "e0", drift(3.0))
    analyse(
        db,
        "e0b",
        MetricResult(
            camera_id="wrist",
            kind="wrist_discrepancy_mm",
            value=7.0,
            unit="mm",
            threshold=3.0,
            flagged=True,
        ),
    )
    with db.write() as uow:
        v = uow.calibrations.create(RIG, cameras=nominal_cameras(rig))
        uow.calibrations.activate(RIG, v.id)
    with db.read() as uow:
        assert uow.alerts.firing(RIG) == []
        resolved = uow.alerts.list_by(state=AlertState.RESOLVED)
        pending = uow.outbox.pending_count()
    assert {r.alert.kind for r in resolved} == {
        AlertKind.FIXED_TAG_DRIFT,
        AlertKind.WRIST_KINEMATIC_DRIFT,
    }
    assert all(f"version {v.id} activated" in r.alert.summary for r in resolved)
    assert pending == 2 * 2 * 2  # (2 firing + 2 resolved) x 2 sinks


def test_activation_of_a_version_lacking_a_camera_fires_calibration_missing(db: Database) -> None:
    rig = load_settings(EXAMPLE, {}).rigs[0]
    cams = nominal_cameras(rig)
    with db.write() as uow:
        partial = uow.calibrations.create(RIG, cameras=cams[:2])
        uow.calibrations.activate(RIG, partial.id)
    with db.read() as uow:
        (missing,) = uow.alerts.firing(RIG)
    assert missing.kind is AlertKind.CALIBRATION_MISSING
    assert missing.camera_id == cams[2].camera_id and missing.severity is Severity.CRITICAL
    with db.write() as uow:  # the start-up check finds it firing already: nothing new
        assert record_calibration_coverage(uow, rig_id=RIG, now=uow.now()) == []
        full = uow.calibrations.create(RIG, cameras=cams)
        uow.calibrations.activate(RIG, full.id)
    with db.read() as uow:
        assert uow.alerts.firing(RIG) == []
        (rec,) = uow.alerts.list_by(state=AlertState.RESOLVED)
    assert rec.alert.id == missing.id


def test_recalibration_failed_then_succeeded(db: Database) -> None:
    with db.write() as uow:
        (f,) = record_recalibration_failed(
            uow, rig_id=RIG, run_id=4, error="pose 3 unreachable", now=uow.now()
        )
        assert (
            record_recalibration_failed(
                uow, rig_id=RIG, run_id=5, error="robot stopped", now=uow.now()
            )
            == []
        )  # already firing: summary updated, no second event
    assert f.type is EventType.FIRING and f.alert.camera_id is None
    with db.read() as uow:
        assert "run 5 failed: robot stopped" in uow.alerts.get(int(f.alert.id)).alert.summary
    with db.write() as uow:
        events = record_recalibration_succeeded(
            uow, rig_id=RIG, run_id=6, detail="version 9, rms 0.2 px", now=uow.now()
        )
    kinds = sorted((e.alert.kind.value, e.type.value) for e in events)
    assert kinds == [
        ("recalibration_failed", "calwatch.alert.resolved"),
        ("recalibration_succeeded", "calwatch.alert.firing"),
    ]
    with db.read() as uow:
        assert uow.alerts.firing(RIG) == []


def test_camera_stale_fires_and_resolves(db: Database) -> None:
    last = datetime.fromtimestamp(1_764_999_000.0, UTC)
    with db.write() as uow:
        (ev,) = record_camera_health(
            uow,
            rig_id=RIG,
            camera_id="side",
            stale=True,
            last_frame_at=last,
            stale_after_s=30.0,
            now=uow.now(),
        )
        assert ev.alert.value == pytest.approx(1000.0)
        assert (
            record_camera_health(
                uow,
                rig_id=RIG,
                camera_id="side",
                stale=True,
                last_frame_at=last,
                stale_after_s=30.0,
                now=uow.now(),
            )
            == []
        )
        (back,) = record_camera_health(
            uow,
            rig_id=RIG,
            camera_id="side",
            stale=False,
            last_frame_at=uow.now(),
            stale_after_s=30.0,
            now=uow.now(),
        )
    assert back.type is EventType.RESOLVED


def test_ack_keeps_the_first(db: Database) -> None:
    (ev,) = analyse(db, "e0", drift(3.0))
    with db.write() as uow:
        a = uow.alerts.ack(int(ev.alert.id), by="ops", now=uow.now())
        b = uow.alerts.ack(int(ev.alert.id), by="someone-else", now=uow.now())
    assert a.acked_by == b.acked_by == "ops" and a.acked_at == b.acked_at
    with pytest.raises(NotFound), db.write() as uow:
        uow.alerts.ack(10**6, by="ops", now=uow.now())


def test_no_sinks_still_records_the_alert(db_url: str) -> None:
    d = Database(db_url, clock=Clock())
    upgrade(d.engine)
    with d.write() as uow:
        uow.rigs.sync([rig_record(load_settings(EXAMPLE, {}).rigs[0])], now=uow.now())
        (ev,) = record_episode_alerts(
            uow, rig_id=RIG, episode_id="e", metrics=[drift(3.0)], now=uow.now()
        )
    with d.read() as uow:
        assert uow.session.scalar(select(func.count(OutboxEvent.id))) == 0
        assert [a.id for a in uow.alerts.firing(RIG)] == [ev.alert.id]
    d.dispose()


# A real server: kill -9 between the outbox write and the delivery; a hanging receiver ----------

SECRET = "whsec_" + base64.b64encode(bytes(range(7, 39))).decode()
TOKENS = {"read": "dev-read-token", "ingest": "dev-ingest-token", "admin": "dev-admin-token"}
CALWATCH = Path(sys.executable).with_name("calwatch")
#: a request of the API must answer well within the 10 s the hanging delivery may take
MAX_LATENCY_S = 2.0


class Receiver:
    """A webhook receiver on a local port: records every request; ``mode`` says what it does
    (``hang``: hold the request until ``release`` is set, then answer 503; ``503``; ``200``)."""

    def __init__(self) -> None:
        self.mode = "hang"
        self.requests: list[tuple[dict[str, str], bytes, int]] = []
        self.hung = threading.Event()
        self.release = threading.Event()
        rx = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers.get("content-length", "0")))
                status = 200 if rx.mode == "200" else 503
                if rx.mode == "hang":
                    rx.hung.set()
                    rx.release.wait(timeout=30.0)
                rx.requests.append(({k.lower(): v for k, v in self.headers.items()}, body, status))
                self.send_response(status)
                self.send_header("content-length", "0")
                self.end_headers()

            def log_message(self, *args: object) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hook"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.release.set()
        self.server.shutdown()
        self.server.server_close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """``calwatch serve`` in a subprocess."""

    def __init__(self, config: Path, log: Path) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = log.open("ab")
        self.proc = subprocess.Popen(
            [str(CALWATCH), "serve", "--config", str(config), "--port", str(self.port)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        self.client = httpx.Client(base_url=self.url, timeout=10.0, trust_env=False)
        deadline = time.monotonic() + 90.0
        while True:
            assert self.proc.poll() is None, log.read_text()[-3000:]
            try:
                if self.client.get("/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "calwatch serve did not come up in 90 s"
            threading.Event().wait(0.1)

    def request(self, method: str, path: str, role: str, **kw: Any) -> tuple[httpx.Response, float]:
        t0 = time.perf_counter()
        r = self.client.request(
            method, path, headers={"Authorization": f"Bearer {TOKENS[role]}"}, **kw
        )
        return r, time.perf_counter() - t0

    def kill9(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)
        self.client.close()
        self.log.close()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self.client.close()
        self.log.close()


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        threading.Event().wait(0.05)


def outbox_row(url: str) -> OutboxEvent | None:
    d = Database(url, clock=time.time)
    try:
        with d.read() as uow:
            row = uow.session.scalars(select(OutboxEvent).order_by(OutboxEvent.id)).first()
            if row is not None:
                uow.session.expunge(row)
            return row
    finally:
        d.dispose()


def test_real_server_killed_before_delivery_delivers_after_restart_and_never_blocks_requests(
    tmp_path: Path, record_property: Callable[[str, object], None]
) -> None:
    """Acceptance 2 and 5 on a real ``calwatch serve`` with its embedded database (SQLite; two
    server starts cost ~10 s each on a busy machine, so PostgreSQL's restart path is covered
    in-process: tests/storage/test_outbox.py, tests/api/test_alerts_api.py).

    The import of a version lacking camera ``side`` writes ``calibration_missing`` and its
    outbox entry in the import's transaction. The receiver hangs on the delivery; meanwhile API
    reads and episode starts answer at once (acceptance 5). The receiver then answers 503, the
    server is killed with SIGKILL before any delivery succeeded, restarted, and delivers the
    event under the same ``webhook-id``, signed so that ``standardwebhooks`` verifies it.
    """
    db_url = f"sqlite:///{tmp_path}/calwatch.db"
    rx = Receiver()
    settings = yaml.safe_load(EXAMPLE.read_text())
    settings.update(
        database_url=db_url,
        spool_dir=str(tmp_path / "spool"),
        alerts=[{"kind": "webhook", "name": "ops-hook", "url": rx.url, "secret": SECRET}],
    )
    config = tmp_path / "calwatch.yaml"
    config.write_text(yaml.safe_dump(settings))
    log = tmp_path / "serve.log"
    rig = load_settings(EXAMPLE, {}).rigs[0]
    cams = [c.to_json() for c in nominal_cameras(rig) if c.camera_id != "side"]
    server = Server(config, log)
    try:
        before = [server.request("GET", "/v1/status", "read")[1] for _ in range(5)]
        r, _ = server.request(
            "POST", "/v1/rigs/arm-1/calibrations?activate=true", "admin", json={"cameras": cams}
        )
        assert r.status_code == 201, r.text
        assert rx.hung.wait(timeout=30.0), "the delivery job never called the receiver"
        during = []
        for i in range(8):
            r, dt = server.request("GET", "/v1/status", "read")
            assert r.status_code == 200
            during.append(dt)
            r, dt = server.request(
                "POST",
                "/v1/rigs/arm-1/episodes",
                "ingest",
                json={"episode_id": f"ep-{i}", "started_at": 1_765_000_000.0 + i},
            )
            assert r.status_code == 201, r.text
            during.append(dt)
        r, dt = server.request("GET", "/v1/alerts?state=firing", "read")
        during.append(dt)
        assert rx.requests == [] and not rx.release.is_set()  # still hanging all along
        (alert,) = r.json()["alerts"]
        assert alert["kind"] == "calibration_missing" and alert["camera_id"] == "side"
        record_property("latency_before_max_s", max(before))
        record_property("latency_during_hang_max_s", max(during))
        record_property("latency_during_hang_median_s", sorted(during)[len(during) // 2])
        assert max(during) < MAX_LATENCY_S, (before, during)
        rx.mode = "503"
        rx.release.set()
        wait_for(
            lambda: (row := outbox_row(db_url)) is not None and row.last_status == 503,
            30.0,
            "the 503 to be recorded",
        )
        server.kill9()
        row = outbox_row(db_url)
        assert row is not None and row.delivered_at is None and row.attempts == 1
    finally:
        server.stop()
    event_id = f"{alert['id']}.firing"
    rx.mode = "200"
    server = Server(config, log)
    try:
        wait_for(
            lambda: any(h["webhook-id"] == event_id and s == 200 for h, _, s in rx.requests),
            60.0,
            "the delivery after the restart",
        )
    finally:
        server.stop()
        rx.close()
    # (camera_stale events of the episodes' silent cameras may follow; they are other events)
    mine = [(h, b, s) for h, b, s in rx.requests if h["webhook-id"] == event_id]
    assert [s for _, _, s in mine] == [503, 200]
    assert rx.requests[0][0]["webhook-id"] == event_id  # the first request was this event's
    headers, body, _ = mine[-1]
    payload = standardwebhooks.Webhook(SECRET).verify(body, headers)
    assert payload["type"] == "calwatch.alert.firing"
    assert payload["data"]["kind"] == "calibration_missing"
    assert payload["data"]["camera_id"] == "side"
    row = outbox_row(db_url)
    assert row is not None and row.delivered_at is not None and row.attempts == 2


def test_daemon_alerting_delivers_and_resends_to_alertmanager(db_url: str, tmp_path: Path) -> None:
    """build_alerting on an injected clock: sinks from the config, the delivery job, and the
    Alertmanager re-send of what fires (one request per period, endsAt renewed)."""
    from service.alerts.delivery import DELIVERY_JOB_ID, RESEND_JOB_ID
    from service.daemon.alerting import STALE_JOB_ID, build_alerting
    from service.daemon.composition import open_database
    from service.daemon.scheduler import ManualScheduler

    sent: list[list[dict[str, Any]]] = []

    def handler(req: httpx.Request) -> httpx.Response:
        assert req.url.path == "/api/v2/alerts"
        sent.append(json.loads(req.content))
        return httpx.Response(200)

    settings = load_settings(EXAMPLE, {}).model_copy(
        update={
            "database_url": db_url,
            "alerts": [AlertSinkConfig(kind="alertmanager", url="http://am:9093")],
        }
    )
    clock = Clock()
    db = open_database(settings, clock=clock)
    sched = ManualScheduler(clock)
    alerting = build_alerting(
        settings, db, sched, clock=clock, transport=httpx.MockTransport(handler)
    )
    try:
        assert RESEND_JOB_ID in sched.job_ids()
        sched.start()
        (ev,) = analyse(db, "ep-1", drift(3.0))  # advances the clock 60 s
        assert sched.run_due() == [DELIVERY_JOB_ID, RESEND_JOB_ID, STALE_JOB_ID]
        delivered, resent = sent  # the event, then the re-send of what fires
        assert delivered[0]["labels"]["camera"] == "overhead" and len(resent) == 1
        clock.advance(60.0)
        sched.run_due()
        assert len(sent) == 3  # delivered once; re-sent every period while it fires
        assert sent[-1][0]["labels"]["alertname"] == "CalwatchFixedTagDrift"
        assert sent[-1][0]["endsAt"] > sent[0][0]["endsAt"]
        with db.read() as uow:
            assert uow.outbox.pending_count() == 0
        assert ev.alert.id.isdigit()
    finally:
        sched.shutdown()
        alerting.close()
        db.dispose()
