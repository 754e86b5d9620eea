"""The delivery worker: retries on schedule, stable webhook-id, 410, give-up, restarts, slow receivers."""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import json
import logging
import random
import socket
import threading
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from typing import Any

import httpx
import pytest
import standardwebhooks
import standardwebhooks.webhooks
from alert_fakes import FakeClock, InMemoryOutbox

from service.alerts.delivery import DeliveryWorker, entries_for, install, resend_to_alertmanager
from service.alerts.events import AlertEvent, EventType, Links, iso8601
from service.alerts.rules import Alert, AlertKind, Severity
from service.alerts.signing import WebhookSecret
from service.alerts.sinks import (
    AlertmanagerSink,
    Outcome,
    OutcomeKind,
    Sink,
    SlackSink,
    WebhookSink,
)

SECRET = "whsec_" + base64.b64encode(bytes(range(100, 132))).decode()
LINKS = Links(base_url="http://calwatch:8080")


def event(alert_id: str = "al-1", camera_id: str = "overhead", **kw: Any) -> AlertEvent:
    a = Alert(
        id=alert_id,
        rig_id="arm-1",
        camera_id=camera_id,
        kind=AlertKind.FIXED_TAG_DRIFT,
        severity=Severity.WARNING,
        summary="drift 2.6 mm",
        started_at=1_765_000_000.0,
        value=2.6,
        threshold=2.0,
        unit="mm",
        episode_id="ep-1",
        **kw,
    )
    return AlertEvent.of(a, EventType.FIRING, 1_765_000_000.0)


def webhook(
    handler: Callable[[httpx.Request], httpx.Response],
    clock: Callable[[], float],
    name: str = "wh",
    client: httpx.Client | None = None,
) -> WebhookSink:
    return WebhookSink(
        name=name,
        url="http://rx/hook",
        secret=WebhookSecret.parse(SECRET),
        links=LINKS,
        client=client or httpx.Client(transport=httpx.MockTransport(handler)),
        clock=clock,
    )


def run_until_idle(
    worker: DeliveryWorker, outbox: InMemoryOutbox, clock: FakeClock, *, max_runs: int = 50
) -> int:
    """Act as the scheduler: run, then jump the injected clock to the next due entry."""
    runs = 0
    while runs < max_runs:
        worker.run_once()
        runs += 1
        pending = [r.entry.next_attempt_at for r in outbox.rows.values() if r.state == "pending"]
        if not pending:
            return runs
        clock.t = max(clock.t, min(pending))
    raise AssertionError("outbox did not drain")


@pytest.fixture
def reference_clock(monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeClock]:
    """The standardwebhooks verifier checks timestamps against its now(): make that our clock."""
    clock = FakeClock()

    class Now(datetime):
        @classmethod
        def now(cls, tz: Any = None) -> Any:
            return datetime.fromtimestamp(clock(), tz=tz or UTC)

    monkeypatch.setattr(standardwebhooks.webhooks, "datetime", Now)
    yield clock


def test_receiver_down_for_ten_minutes_gets_the_event_with_one_webhook_id(
    reference_clock: FakeClock,
) -> None:
    clock = reference_clock
    t0 = clock()
    attempts: list[tuple[float, httpx.Headers, bytes, bool]] = []
    verifier = standardwebhooks.Webhook(SECRET)

    def receiver(req: httpx.Request) -> httpx.Response:
        verifier.verify(
            req.content, dict(req.headers)
        )  # every attempt is validly signed, at its time
        up = clock() - t0 >= 600.0
        attempts.append((clock(), req.headers, req.content, up))
        return httpx.Response(200 if up else 503)

    outbox = InMemoryOutbox()
    outbox.add(entries_for([event()], ["wh"], t0))
    worker = DeliveryWorker(
        unit_of_work=outbox.unit_of_work,
        sinks={"wh": webhook(receiver, clock)},
        clock=clock,
        rng=random.Random(3),
    )
    run_until_idle(worker, outbox, clock)
    assert outbox.state_of("al-1.firing:wh") == "delivered"
    times = [a[0] - t0 for a in attempts]
    assert [a[3] for a in attempts] == [False, False, False, True]
    assert times[0] == 0.0 and 5.0 <= times[1] <= 5.5 and 300.0 <= times[2] <= 329.5
    assert 1800.0 <= times[3] <= 1950.0  # the 30 min slot, plus at most 10 % of its gap
    assert {a[1]["webhook-id"] for a in attempts} == {"al-1.firing"}
    assert len({a[1]["webhook-timestamp"] for a in attempts}) == 4  # each attempt signed afresh
    body = verifier.verify(attempts[-1][2], dict(attempts[-1][1]))
    assert body["type"] == "calwatch.alert.firing" and body["data"]["id"] == "al-1"
    assert outbox.rows["al-1.firing:wh"].entry.attempts == 4


def test_retry_after_is_honoured(reference_clock: FakeClock) -> None:
    clock = reference_clock
    t0 = clock()
    seen: list[float] = []

    def receiver(req: httpx.Request) -> httpx.Response:
        seen.append(clock() - t0)
        return (
            httpx.Response(429, headers={"retry-after": "900"})
            if len(seen) == 1
            else httpx.Response(200)
        )

    outbox = InMemoryOutbox()
    outbox.add(entries_for([event()], ["wh"], t0))
    worker = DeliveryWorker(
        unit_of_work=outbox.unit_of_work,
        sinks={"wh": webhook(receiver, clock)},
        clock=clock,
        rng=random.Random(0),
    )
    run_until_idle(worker, outbox, clock)
    assert seen == [0.0, 900.0]  # not at 5 s: the receiver asked for 15 min


def test_gives_up_after_a_day_and_logs_it(caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock()
    t0 = clock()
    seen: list[float] = []

    def receiver(req: httpx.Request) -> httpx.Response:
        seen.append(clock() - t0)
        return httpx.Response(500)

    outbox = InMemoryOutbox()
    outbox.add(entries_for([event()], ["wh"], t0))
    worker = DeliveryWorker(
        unit_of_work=outbox.unit_of_work,
        sinks={"wh": webhook(receiver, clock)},
        clock=clock,
        rng=random.Random(1),
    )
    with caplog.at_level(logging.ERROR, logger="calwatch.alerts"):
        run_until_idle(worker, outbox, clock)
    assert len(seen) == 10 and seen[-1] <= worker.schedule.max_age_s
    assert seen[-1] >= 86400.0
    assert outbox.state_of("al-1.firing:wh") == "failed"
    assert "gave up after 10 attempts" in outbox.rows["al-1.firing:wh"].last_error
    assert any("gave up" in r.getMessage() for r in caplog.records)


def test_410_disables_the_sink_and_others_go_on(caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock()
    gone_calls: list[str] = []
    ok_calls: list[str] = []

    def gone(req: httpx.Request) -> httpx.Response:
        gone_calls.append(req.headers["webhook-id"])
        return httpx.Response(410)

    def ok(req: httpx.Request) -> httpx.Response:
        ok_calls.append(req.headers["webhook-id"])
        return httpx.Response(200)

    outbox = InMemoryOutbox()
    outbox.add(entries_for([event("a"), event("b"), event("c")], ["dead", "live"], clock()))
    worker = DeliveryWorker(
        unit_of_work=outbox.unit_of_work,
        sinks={"dead": webhook(gone, clock, "dead"), "live": webhook(ok, clock, "live")},
        clock=clock,
    )
    with caplog.at_level(logging.ERROR, logger="calwatch.alerts"):
        report = worker.run_once()
    assert len(gone_calls) == 1  # the first 410 stops the rest of that sink
    assert sorted(ok_calls) == ["a.firing", "b.firing", "c.firing"]
    assert report.disabled_sinks == ["dead"] and "dead" in outbox.disabled
    # the one that met the 410 is held with the others (a re-enabled sink gets it first);
    # the others are held, not attempted and not dropped
    assert outbox.state_of("a.firing:dead") == "pending"
    assert [outbox.rows[f"{x}.firing:dead"].entry.attempts for x in "abc"] == [1, 0, 0]
    assert all(outbox.state_of(f"{x}.firing:dead") == "pending" for x in "bc")
    assert any("410 Gone" in r.getMessage() and r.levelno == logging.ERROR for r in caplog.records)
    # new events for a disabled sink are never claimed
    outbox.add(entries_for([event("d")], ["dead"], clock()))
    assert worker.run_once().delivered == []
    assert len(gone_calls) == 1


def test_slack_400_is_permanent_and_not_retried() -> None:
    clock = FakeClock()
    calls: list[int] = []

    def slack(req: httpx.Request) -> httpx.Response:
        calls.append(1)
        return httpx.Response(400, text="invalid_blocks")

    sink = SlackSink(
        name="slack",
        url="https://hooks.slack.test/x",
        links=LINKS,
        client=httpx.Client(transport=httpx.MockTransport(slack)),
        clock=clock,
    )
    outbox = InMemoryOutbox()
    outbox.add(entries_for([event()], ["slack"], clock()))
    run_until_idle(
        DeliveryWorker(unit_of_work=outbox.unit_of_work, sinks={"slack": sink}, clock=clock),
        outbox,
        clock,
    )
    assert calls == [1] and outbox.state_of("al-1.firing:slack") == "failed"
    assert "invalid_blocks" in outbox.rows["al-1.firing:slack"].last_error


def test_a_run_that_dies_after_claiming_is_resumed_after_its_lease() -> None:
    clock = FakeClock()
    ids: list[str] = []

    def receiver(req: httpx.Request) -> httpx.Response:
        ids.append(req.headers["webhook-id"])
        return httpx.Response(200)

    outbox = InMemoryOutbox()
    outbox.add(entries_for([event()], ["wh"], clock()))
    # a process claimed the entry, sent nothing (killed), and never recorded an outcome
    (claimed,) = outbox.claim_due(now=clock(), limit=10, lease_s=300.0)
    worker = DeliveryWorker(
        unit_of_work=outbox.unit_of_work, sinks={"wh": webhook(receiver, clock)}, clock=clock
    )
    assert worker.run_once().delivered == []  # still leased
    clock.advance(300.0)
    assert worker.run_once().delivered == [claimed.id]
    assert ids == ["al-1.firing"]


class RaisingSink:
    name = "bug"

    def deliver(self, event: AlertEvent) -> Outcome:
        raise RuntimeError("sink bug")


def test_a_sink_that_raises_is_retried_and_does_not_stop_others() -> None:
    clock = FakeClock()
    outbox = InMemoryOutbox()
    outbox.add(entries_for([event()], ["bug", "wh"], clock()))
    sinks: dict[str, Sink] = {
        "bug": RaisingSink(),
        "wh": webhook(lambda r: httpx.Response(200), clock),
    }
    report = DeliveryWorker(unit_of_work=outbox.unit_of_work, sinks=sinks, clock=clock).run_once()
    assert report.delivered == ["al-1.firing:wh"] and report.rescheduled == ["al-1.firing:bug"]
    assert "sink bug" in outbox.rows["al-1.firing:bug"].last_error


def test_an_entry_of_an_unconfigured_sink_fails_with_a_reason() -> None:
    clock = FakeClock()
    outbox = InMemoryOutbox()
    outbox.add(entries_for([event()], ["removed"], clock()))
    DeliveryWorker(unit_of_work=outbox.unit_of_work, sinks={}, clock=clock).run_once()
    assert "no sink named 'removed'" in outbox.rows["al-1.firing:removed"].last_error


# slow and hanging receivers --------------------------------------------------------------------


@contextlib.contextmanager
def hanging_server() -> Iterator[str]:
    """A TCP server that accepts connections and never answers."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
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


def test_a_hanging_receiver_costs_bounded_time_and_no_open_transaction() -> None:
    timeout_s = 0.2
    budget_s = 0.5
    with hanging_server() as url:
        client = httpx.Client(timeout=httpx.Timeout(timeout_s))
        sink = WebhookSink(
            name="wh",
            url=url,
            secret=WebhookSecret.parse(SECRET),
            links=LINKS,
            client=client,
            clock=time.time,
        )
        outbox = InMemoryOutbox()
        # six cameras: six lanes, each due at once (one lane would send its events one by one)
        outbox.add(
            entries_for([event(f"al-{i}", f"cam-{i}") for i in range(6)], ["wh"], time.time())
        )
        in_request = threading.Event()
        overlaps: list[str] = []

        @contextlib.contextmanager
        def uow() -> Iterator[InMemoryOutbox]:
            if in_request.is_set():
                overlaps.append("unit of work opened during a request")
            with outbox.unit_of_work() as s:
                yield s

        class Watched:
            name = "wh"

            def deliver(self, ev: AlertEvent) -> Outcome:
                in_request.set()
                try:
                    return sink.deliver(ev)
                finally:
                    in_request.clear()

        worker = DeliveryWorker(
            unit_of_work=uow,
            sinks={"wh": Watched()},
            clock=time.time,
            time_budget_s=budget_s,
            lease_s=60.0,
        )
        t = time.perf_counter()
        report = worker.run_once()
        elapsed_s = time.perf_counter() - t
    print(
        f"hanging receiver: run took {elapsed_s:.3f} s for {len(report.rescheduled)} timed-out "
        f"attempts and {len(report.returned)} returned (timeout {timeout_s} s, budget {budget_s} s)"
    )
    # the run stops starting requests once the budget is spent: at most budget + one timeout
    assert elapsed_s < budget_s + timeout_s + 0.5
    assert 1 <= len(report.rescheduled) <= 4 and len(report.rescheduled) + len(report.returned) == 6
    assert all("timed out" in outbox.rows[i].last_error for i in report.rescheduled)
    assert overlaps == []


def test_install_adds_one_coalescing_instance() -> None:
    from apscheduler.schedulers.background import BackgroundScheduler

    scheduler = BackgroundScheduler()
    outbox = InMemoryOutbox()
    worker = DeliveryWorker(unit_of_work=outbox.unit_of_work, sinks={}, clock=FakeClock())
    install(scheduler, worker, interval_s=2.0, resend=lambda: None, resend_interval_s=60.0)
    jobs = {j.id: j for j in scheduler.get_jobs()}
    assert set(jobs) == {"calwatch-alert-delivery", "calwatch-alertmanager-resend"}
    for j in jobs.values():
        assert j.max_instances == 1 and j.coalesce is True


def test_alertmanager_resend_sends_firing_and_recently_resolved() -> None:
    clock = FakeClock()
    bodies: list[Any] = []

    def am(req: httpx.Request) -> httpx.Response:
        bodies.append(json.loads(req.content))
        return httpx.Response(200)

    sink = AlertmanagerSink(
        name="am",
        url="http://am:9093",
        links=LINKS,
        client=httpx.Client(transport=httpx.MockTransport(am)),
        clock=clock,
    )
    fire = event("f").alert
    start = clock() - 900
    old = dataclasses.replace(event("old").alert, started_at=start, resolved_at=clock() - 600)
    recent = dataclasses.replace(
        event("new", "wrist").alert, started_at=start, resolved_at=clock() - 60
    )
    # an older alert of the firing one's labels, resolved a minute ago: never re-sent beside it
    # (Alertmanager keeps one alert per label set; it would end the firing one)
    shadow = dataclasses.replace(event("older").alert, started_at=start, resolved_at=clock() - 50)

    class Reader:
        def firing_alerts(self) -> list[Alert]:
            return [fire]

        def resolved_since(self, t: float) -> list[Alert]:
            return [a for a in (old, recent, shadow) if (a.resolved_at or 0) >= t]

    @contextlib.contextmanager
    def reader() -> Iterator[Reader]:
        yield Reader()

    out = resend_to_alertmanager({"am": sink, "log": RaisingSink()}, reader, clock)
    assert out["am"].kind is OutcomeKind.DELIVERED
    assert len(bodies[0]) == 2  # the one resolved 10 min ago is no longer re-sent
    assert [a["labels"]["camera"] for a in bodies[0]] == ["overhead", "wrist"]
    assert bodies[0][0]["endsAt"] > iso8601(clock())  # firing: valid into the future
    assert bodies[0][1]["endsAt"] == iso8601(clock() - 60)  # resolved: ends when it resolved
    assert resend_to_alertmanager({"am": sink}, reader, clock, disabled=["am"]) == {}
