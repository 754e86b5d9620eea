"""Finding 2 of issue 14: per (rig, camera, kind) a receiver never gets an older state of an
alert after a newer one, on the in-memory outbox, on SQLite and PostgreSQL, across a restart."""

from __future__ import annotations

import base64
import dataclasses
import json
import random
from collections.abc import Callable
from typing import Any

import httpx
import pytest
from alert_fakes import FakeClock, InMemoryOutbox

from service.alerts.delivery import DeliveryWorker, entries_for
from service.alerts.events import AlertEvent, EventType, Links
from service.alerts.rules import Alert, AlertKind, Severity
from service.alerts.signing import WebhookSecret
from service.alerts.sinks import AlertmanagerSink, WebhookSink
from service.storage import Database
from service.storage.outbox import OutboxRepository, outbox_units
from service.storage.tables import OutboxEvent

SECRET = "whsec_" + base64.b64encode(bytes(range(40, 72))).decode()
LINKS = Links(base_url="http://cw")
T0 = 1_765_000_000.0


def alert(alert_id: str, started_at: float, resolved_at: float | None = None) -> Alert:
    return Alert(
        id=alert_id,
        rig_id="arm-1",
        camera_id="overhead",
        kind=AlertKind.FIXED_TAG_DRIFT,
        severity=Severity.WARNING,
        summary=f"drift of alert {alert_id}",
        started_at=started_at,
        value=2.6,
        threshold=2.0,
        unit="mm",
        episode_id="ep-1",
        resolved_at=resolved_at,
    )


def firing(alert_id: str, t: float) -> AlertEvent:
    return AlertEvent.of(alert(alert_id, t), EventType.FIRING, t)


def resolved(alert_id: str, started_at: float, t: float) -> AlertEvent:
    return AlertEvent.of(alert(alert_id, started_at, t), EventType.RESOLVED, t)


Handler = Callable[[httpx.Request], httpx.Response]


class Receiver:
    """Records each accepted event id; answers by ``rule(event type, webhook-id)``."""

    def __init__(self, rule: Callable[[str, str], int]) -> None:
        self.rule = rule
        self.accepted: list[str] = []
        self.attempts: list[str] = []

    def __call__(self, req: httpx.Request) -> httpx.Response:
        body = json.loads(req.content)
        event_id = req.headers.get("webhook-id") or _am_event_id(body)
        self.attempts.append(event_id)
        status = self.rule(_type_of(body), event_id)
        if status < 300:
            self.accepted.append(event_id)
        return httpx.Response(status)


def _type_of(body: Any) -> str:
    if isinstance(body, list):  # Alertmanager: ended alerts are resolved
        return "resolved" if body[0]["endsAt"] < body[0]["startsAt"][:4] + "9" else "firing"
    return "resolved" if body["type"].endswith("resolved") else "firing"


def _am_event_id(body: Any) -> str:
    return str(body[0]["annotations"]["summary"])


def webhook(handler: Handler, clock: Callable[[], float]) -> WebhookSink:
    return WebhookSink(
        name="wh",
        url="http://rx/hook",
        secret=WebhookSecret.parse(SECRET),
        links=LINKS,
        client=httpx.Client(transport=httpx.MockTransport(handler)),
        clock=clock,
    )


def never_older(accepted: list[str], written: list[str]) -> None:
    """What the receiver accepted, as positions in the lane's write order, only ever grows."""
    order = [written.index(e) for e in accepted]
    assert order == sorted(set(order)), f"older after newer: {accepted} (written {written})"


def drain(worker: DeliveryWorker, clock: FakeClock, due: Callable[[], list[float]]) -> None:
    for _ in range(60):
        r = worker.run_once()
        times = due()
        if not times:
            return
        if not (r.delivered or r.failed or getattr(r, "superseded", [])):
            # what is due waits behind its lane's head: go on to the next time after now
            clock.t = min([t for t in times if t > clock.t], default=clock.t + 1.0)
    raise AssertionError("the outbox did not drain")


def mem_due(outbox: InMemoryOutbox) -> Callable[[], list[float]]:
    return lambda: [r.entry.next_attempt_at for r in outbox.rows.values() if r.state == "pending"]


def test_a_receiver_that_fails_firing_gets_resolved_and_never_firing_after_it() -> None:
    """The issue's run: 500 to the first sends of 1.firing, 1.resolved written at 12 s."""
    clock = FakeClock(T0)
    rx = Receiver(lambda kind, _id: 500 if kind == "firing" else 200)
    outbox = InMemoryOutbox()
    worker = DeliveryWorker(
        unit_of_work=outbox.unit_of_work,
        sinks={"wh": webhook(rx, clock)},
        clock=clock,
        rng=random.Random(0),
    )
    outbox.add(entries_for([firing("1", T0)], ["wh"], T0))
    worker.run_once()  # 500
    clock.t = T0 + 6.0
    worker.run_once()  # 500 again: next try in 5 min
    clock.t = T0 + 12.0
    outbox.add(entries_for([resolved("1", T0, clock.t)], ["wh"], clock.t))
    worker.run_once()
    assert rx.accepted == ["1.resolved"]  # at once, at 12 s
    drain(worker, clock, mem_due(outbox))
    assert rx.accepted == ["1.resolved"]
    assert rx.attempts == ["1.firing", "1.firing", "1.resolved"]  # never firing after resolved
    assert outbox.state_of("1.firing:wh") == "superseded"
    assert "superseded by 1.resolved" in outbox.rows["1.firing:wh"].last_error


def test_a_newer_alert_waits_for_the_older_ones_resolved() -> None:
    """16.resolved fails its first send; 19.firing, written meanwhile, waits behind it."""
    clock = FakeClock(T0)
    failed_once: set[str] = set()

    def rule(kind: str, event_id: str) -> int:
        if event_id == "16.resolved" and event_id not in failed_once:
            failed_once.add(event_id)
            return 500
        return 200

    rx = Receiver(rule)
    outbox = InMemoryOutbox()
    worker = DeliveryWorker(
        unit_of_work=outbox.unit_of_work,
        sinks={"wh": webhook(rx, clock)},
        clock=clock,
        rng=random.Random(0),
    )
    written = ["16.firing", "16.resolved", "19.firing"]
    outbox.add(entries_for([firing("16", T0)], ["wh"], T0))
    worker.run_once()
    clock.t = T0 + 60.0
    outbox.add(entries_for([resolved("16", T0, clock.t)], ["wh"], clock.t))
    worker.run_once()  # 500
    clock.t = T0 + 62.0
    outbox.add(entries_for([firing("19", clock.t)], ["wh"], clock.t))
    assert worker.run_once().delivered == []  # 19.firing waits for 16.resolved
    drain(worker, clock, mem_due(outbox))
    assert rx.accepted == written
    never_older(rx.accepted, written)


def test_other_lanes_are_not_held_up_by_a_failing_one() -> None:
    clock = FakeClock(T0)
    rx = Receiver(lambda kind, event_id: 500 if event_id == "1.firing" else 200)
    outbox = InMemoryOutbox()
    other = AlertEvent.of(
        dataclasses.replace(alert("2", T0), camera_id="side"), EventType.FIRING, T0
    )
    outbox.add(entries_for([firing("1", T0), other], ["wh"], T0))
    report = DeliveryWorker(
        unit_of_work=outbox.unit_of_work, sinks={"wh": webhook(rx, clock)}, clock=clock
    ).run_once()
    assert report.delivered == ["2.firing:wh"] and report.rescheduled == ["1.firing:wh"]


def test_alertmanager_gets_the_newest_state_of_a_lane() -> None:
    """Alertmanager keeps one alert per label set: 19.firing supersedes an undelivered
    16.resolved (sending it after would end the firing alert)."""
    clock = FakeClock(T0)
    bodies: list[Any] = []
    up = {"ok": False}

    def am(req: httpx.Request) -> httpx.Response:
        bodies.append(json.loads(req.content))
        return httpx.Response(200 if up["ok"] else 503)

    sink = AlertmanagerSink(
        name="am",
        url="http://am:9093",
        links=LINKS,
        client=httpx.Client(transport=httpx.MockTransport(am)),
        clock=clock,
    )
    outbox = InMemoryOutbox()
    worker = DeliveryWorker(
        unit_of_work=outbox.unit_of_work, sinks={"am": sink}, clock=clock, rng=random.Random(0)
    )
    outbox.add(entries_for([firing("16", T0)], ["am"], T0))
    up["ok"] = True
    worker.run_once()
    up["ok"] = False
    clock.t = T0 + 60.0
    outbox.add(entries_for([resolved("16", T0, clock.t)], ["am"], clock.t))
    worker.run_once()  # 503
    clock.t = T0 + 62.0
    outbox.add(entries_for([firing("19", clock.t)], ["am"], clock.t))
    up["ok"] = True
    report = worker.run_once()
    assert report.superseded == ["16.resolved:am"] and report.delivered == ["19.firing:am"]
    drain(worker, clock, mem_due(outbox))
    last = bodies[-1][0]
    assert (
        last["annotations"]["summary"] == "drift of alert 19" and last["endsAt"] > last["startsAt"]
    )


# the SQL outbox, across a restart ------------------------------------------------------------


def sql_due(db: Database) -> Callable[[], list[float]]:
    def due() -> list[float]:
        with db.read() as uow:
            rows = uow.session.query(OutboxEvent).filter(
                OutboxEvent.delivered_at.is_(None), OutboxEvent.disabled.is_(False)
            )
            return [r.next_attempt_at.timestamp() for r in rows]

    return due


def test_order_holds_across_a_restart_on_both_databases(migrated_db: Database) -> None:
    """A receiver that fails every ``firing`` and accepts ``resolved``: the first daemon's
    worker fails 1.firing twice; the daemon restarts (a new Database and worker on the same
    URL); 1.resolved, written then, is delivered and 1.firing never is; then 2.firing of the
    same lane (failing too) and 2.resolved: the receiver again gets only the resolved."""
    db = migrated_db
    clock = db.clock
    rx = Receiver(lambda kind, _id: 500 if kind == "firing" else 200)
    with db.write() as uow:
        OutboxRepository(uow.session).add(entries_for([firing("a1", clock())], ["wh"], clock()))
    first = DeliveryWorker(
        unit_of_work=outbox_units(db), sinks={"wh": webhook(rx, clock)}, clock=clock
    )
    assert len(first.run_once().rescheduled) == 1
    clock.advance(6.0)  # type: ignore[attr-defined]
    assert len(first.run_once().rescheduled) == 1
    db.dispose()

    db2 = Database(db.url, clock=clock)
    try:
        clock.advance(6.0)  # type: ignore[attr-defined]
        with db2.write() as uow:
            OutboxRepository(uow.session).add(
                entries_for([resolved("a1", T0, clock())], ["wh"], clock())
            )
        second = DeliveryWorker(
            unit_of_work=outbox_units(db2),
            sinks={"wh": webhook(rx, clock)},
            clock=clock,
            rng=random.Random(0),
        )
        second.run_once()
        assert rx.accepted == ["a1.resolved"]
        clock.advance(60.0)  # type: ignore[attr-defined]
        with db2.write() as uow:
            OutboxRepository(uow.session).add(entries_for([firing("a2", clock())], ["wh"], clock()))
        second.run_once()  # 500
        clock.advance(30.0)  # type: ignore[attr-defined]
        with db2.write() as uow:
            OutboxRepository(uow.session).add(
                entries_for([resolved("a2", clock() - 30.0, clock())], ["wh"], clock())
            )
        drain(second, clock, sql_due(db2))  # type: ignore[arg-type]
        assert rx.accepted == ["a1.resolved", "a2.resolved"]
        assert rx.attempts == ["a1.firing", "a1.firing", "a1.resolved", "a2.firing", "a2.resolved"]
        with db2.read() as uow:
            rows = {r.event_id: r for r in uow.session.query(OutboxEvent)}
            assert rows["a1.firing"].superseded_by == "a1.resolved"
            assert rows["a2.firing"].superseded_by == "a2.resolved"
            assert rows["a1.firing"].delivered_at is None and rows["a1.firing"].disabled
            assert OutboxRepository(uow.session).pending_count() == 0
    finally:
        db2.dispose()


def test_an_in_flight_head_blocks_its_lane_and_is_never_superseded(migrated_db: Database) -> None:
    """Another daemon holds a1.firing (claimed, request on the wire): a1.resolved waits, and
    1.firing is not marked superseded under it."""
    db = migrated_db
    clock = db.clock
    with db.write() as uow:
        OutboxRepository(uow.session).add(entries_for([firing("a1", clock())], ["wh"], clock()))
    with db.write() as uow:
        repo = OutboxRepository(uow.session)
        (held,) = repo.claim(
            [p.id for p in repo.pending("wh", now=clock())], now=clock(), lease_s=120.0
        )
    with db.write() as uow:
        OutboxRepository(uow.session).add(
            entries_for([resolved("a1", T0, clock() + 1)], ["wh"], clock())
        )
    rx = Receiver(lambda kind, _id: 200)
    worker = DeliveryWorker(
        unit_of_work=outbox_units(db), sinks={"wh": webhook(rx, clock)}, clock=clock
    )
    report = worker.run_once()
    assert report.delivered == [] and report.superseded == [] and rx.attempts == []
    with db.write() as uow:  # the other daemon's delivery lands
        OutboxRepository(uow.session).mark_delivered(held.id, now=clock(), attempts=1)
    assert len(worker.run_once().delivered) == 1 and rx.accepted == ["a1.resolved"]


@pytest.mark.parametrize("n", [3])
def test_a_burst_of_one_lane_drains_in_one_run_in_order(n: int) -> None:
    clock = FakeClock(T0)
    rx = Receiver(lambda kind, _id: 200)
    outbox = InMemoryOutbox()
    events: list[AlertEvent] = []
    for i in range(n):
        events += [firing(str(i), T0 + i), resolved(str(i), T0 + i, T0 + i + 0.5)]
    outbox.add(entries_for(events, ["wh"], T0))
    report = DeliveryWorker(
        unit_of_work=outbox.unit_of_work, sinks={"wh": webhook(rx, clock)}, clock=clock
    ).run_once()
    # every firing had its resolved behind it, undelivered: only the resolved go out, in order
    assert rx.accepted == [f"{i}.resolved" for i in range(n)]
    assert len(report.superseded) == n


def test_a_failing_head_stops_the_rest_of_its_lane_in_the_same_run() -> None:
    """16.resolved and 19.firing are both due (the sink was down); 16.resolved fails: 19.firing,
    claimed with it, is given back unsent."""
    clock = FakeClock(T0)
    rx = Receiver(lambda kind, event_id: 500 if event_id == "16.resolved" else 200)
    outbox = InMemoryOutbox()
    outbox.add(entries_for([resolved("16", T0 - 60.0, T0), firing("19", T0)], ["wh"], T0))
    report = DeliveryWorker(
        unit_of_work=outbox.unit_of_work, sinks={"wh": webhook(rx, clock)}, clock=clock
    ).run_once()
    assert rx.attempts == ["16.resolved"] and rx.accepted == []
    assert report.rescheduled == ["16.resolved:wh"] and report.returned == ["19.firing:wh"]
    assert outbox.rows["19.firing:wh"].entry.attempts == 0
