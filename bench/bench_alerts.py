"""Alert figures: rule cost, delivery throughput, and what a hanging receiver costs.

- rules: ``evaluate_episode`` per analysed episode (4 cameras, every metric kind).
- delivery: entries per second from a SQLite outbox to a local HTTP receiver (real sockets).
- hanging receiver: how long one delivery run lasts against a server that never answers, and
  how long an outbox write (what ingest and analysis do) takes meanwhile from another thread.
"""

from __future__ import annotations

import base64
import contextlib
import socket
import statistics
import tempfile
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx

from service.alerts import (
    AlertEvent,
    DeliveryWorker,
    EventType,
    Links,
    MetricResult,
    RuleConfig,
    WebhookSecret,
    WebhookSink,
    entries_for,
    evaluate_episode,
)
from service.alerts.rules import METRIC_ALERT_KIND, Alert, AlertKind, Severity
from service.storage import Database, upgrade
from service.storage.outbox import OutboxRepository, outbox_units

SECRET = WebhookSecret.parse("whsec_" + base64.b64encode(bytes(range(32))).decode())
LINKS = Links(base_url="http://127.0.0.1:8080")


def _event(i: int) -> AlertEvent:
    a = Alert(
        id=f"bench-{i}",
        rig_id="arm-1",
        camera_id="overhead",
        kind=AlertKind.FIXED_TAG_DRIFT,
        severity=Severity.WARNING,
        summary="drift 2.6 mm",
        started_at=time.time(),
        value=2.6,
        threshold=2.0,
        unit="mm",
        episode_id=f"ep-{i}",
    )
    return AlertEvent.of(a, EventType.FIRING, a.started_at)


def _bench_rules(n: int) -> dict[str, Any]:
    metrics = [
        MetricResult(
            camera_id=cam, kind=k, value=1.0 + (i % 3), unit="mm", threshold=2.0, flagged=i % 3 == 2
        )
        for cam in ("c0", "c1", "c2", "c3")
        for i, k in enumerate(METRIC_ALERT_KIND)
    ]
    cfg = RuleConfig()
    firing: list[Alert] = []
    t = time.perf_counter()
    for e in range(n):
        d = evaluate_episode(
            rig_id="arm-1",
            episode_id=f"ep-{e}",
            metrics=metrics,
            firing=firing,
            now=float(e),
            config=cfg,
        )
        firing = [*d.fired, *d.kept]
    dt = time.perf_counter() - t
    return {
        "benchmark": "alerts",
        "metric": "rules_per_episode",
        "value": round(dt / n * 1e6, 1),
        "unit": "us",
        "note": f"{len(metrics)} metrics over 4 cameras, {n} episodes",
    }


class _Ok(BaseHTTPRequestHandler):
    def do_POST(self) -> None:
        self.rfile.read(int(self.headers.get("content-length", 0)))
        self.send_response(204)
        self.end_headers()

    def log_message(self, format: str, *args: Any) -> None:
        return


@contextlib.contextmanager
def _server() -> Iterator[str]:
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _Ok)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}/hook"
    finally:
        srv.shutdown()
        srv.server_close()


@contextlib.contextmanager
def _hanging() -> Iterator[str]:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(64)
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        srv.settimeout(0.05)
        while not stop.is_set():
            with contextlib.suppress(OSError):
                held.append(srv.accept()[0])

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{srv.getsockname()[1]}/hook"
    finally:
        stop.set()
        t.join()
        for c in held:
            c.close()
        srv.close()


def _db(tmp: Path) -> Database:
    db = Database(f"sqlite:///{tmp}/bench.db", clock=time.time)
    upgrade(db.engine)
    return db


def _bench_throughput(tmp: Path, n: int) -> dict[str, Any]:
    db = _db(tmp / "tp")
    with db.write() as uow:
        OutboxRepository(uow.session).add(
            entries_for([_event(i) for i in range(n)], ["wh"], time.time())
        )
    with _server() as url, httpx.Client(timeout=5.0) as client:
        sink = WebhookSink(
            name="wh", url=url, secret=SECRET, links=LINKS, client=client, clock=time.time
        )
        worker = DeliveryWorker(
            unit_of_work=outbox_units(db), sinks={"wh": sink}, clock=time.time, batch_size=50
        )
        t = time.perf_counter()
        delivered = 0
        while delivered < n:
            delivered += len(worker.run_once().delivered)
        dt = time.perf_counter() - t
    db.dispose()
    return {
        "benchmark": "alerts",
        "metric": "delivery_throughput",
        "value": round(n / dt, 1),
        "unit": "entries/s",
        "note": f"{n} signed webhooks, SQLite outbox, local HTTP/1.1 receiver, one worker",
    }


def _bench_hanging(tmp: Path, n: int, timeout_s: float, budget_s: float) -> list[dict[str, Any]]:
    db = _db(tmp / "hang")
    with db.write() as uow:
        OutboxRepository(uow.session).add(
            entries_for([_event(i) for i in range(n)], ["wh"], time.time())
        )
    writes_ms: list[float] = []
    with _hanging() as url, httpx.Client(timeout=httpx.Timeout(timeout_s)) as client:
        sink = WebhookSink(
            name="wh", url=url, secret=SECRET, links=LINKS, client=client, clock=time.time
        )
        worker = DeliveryWorker(
            unit_of_work=outbox_units(db),
            sinks={"wh": sink},
            clock=time.time,
            time_budget_s=budget_s,
            lease_s=max(60.0, 3 * budget_s),
        )
        run_s: list[float] = []

        def job() -> None:
            t = time.perf_counter()
            worker.run_once()
            run_s.append(time.perf_counter() - t)

        th = threading.Thread(target=job)
        th.start()
        i = n
        while th.is_alive():
            t = time.perf_counter()
            with db.write() as uow:  # what analysis does: write a change and its outbox rows
                OutboxRepository(uow.session).add(entries_for([_event(i)], ["log"], time.time()))
            writes_ms.append((time.perf_counter() - t) * 1e3)
            i += 1
            th.join(timeout=0.05)
    db.dispose()
    return [
        {
            "benchmark": "alerts",
            "metric": "hanging_receiver_run",
            "value": round(run_s[0], 3),
            "unit": "s",
            "note": f"{n} due entries, timeout {timeout_s} s, run budget {budget_s} s",
        },
        {
            "benchmark": "alerts",
            "metric": "outbox_write_during_hang_p50",
            "value": round(statistics.median(writes_ms), 2),
            "unit": "ms",
            "note": f"{len(writes_ms)} writes from another thread (SQLite WAL)",
        },
        {
            "benchmark": "alerts",
            "metric": "outbox_write_during_hang_max",
            "value": round(max(writes_ms), 2),
            "unit": "ms",
            "note": "no transaction is open while a request is in flight",
        },
    ]


def run(quick: bool = False) -> list[dict[str, Any]]:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rows = [_bench_rules(200 if quick else 2000)]
        rows.append(_bench_throughput(tmp, 50 if quick else 300))
        rows += _bench_hanging(tmp, 10, 0.5 if quick else 1.0, 1.0 if quick else 3.0)
    return rows
