"""The SQL outbox under the real delivery worker, on SQLite and PostgreSQL."""

from __future__ import annotations

import base64
import random
from typing import Any

import httpx
import pytest

from service.alerts.delivery import DeliveryWorker, entries_for
from service.alerts.events import AlertEvent, EventType, Links
from service.alerts.rules import Alert, AlertKind, Severity
from service.alerts.signing import WebhookSecret
from service.alerts.sinks import WebhookSink
from service.storage import Database
from service.storage.outbox import OutboxRepository, outbox_units
from service.storage.tables import OutboxEvent

SECRET = "whsec_" + base64.b64encode(bytes(range(32))).decode()


def event(alert_id: str = "a1", camera_id: str = "overhead") -> AlertEvent:
    alert = Alert(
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
    )
    return AlertEvent.of(alert, EventType.FIRING, 1_765_000_000.0)


def sink(name: str, statuses: list[int], seen: list[str], clock: Any) -> WebhookSink:
    def handler(req: httpx.Request) -> httpx.Response:
        seen.append(req.headers["webhook-id"])
        return httpx.Response(statuses.pop(0) if statuses else 200)

    return WebhookSink(
        name=name,
        url="http://rx/hook",
        secret=WebhookSecret.parse(SECRET),
        links=Links(base_url="http://cw"),
        client=httpx.Client(transport=httpx.MockTransport(handler)),
        clock=clock,
    )


def test_outbox_write_commits_with_its_cause_or_not_at_all(migrated_db: Database) -> None:
    db = migrated_db
    with pytest.raises(RuntimeError), db.write() as uow:
        OutboxRepository(uow.session).add(entries_for([event()], ["wh"], db.clock()))
        raise RuntimeError("the cause's transaction fails")
    with db.read() as uow:
        assert OutboxRepository(uow.session).pending_count() == 0
    with db.write() as uow:
        repo = OutboxRepository(uow.session)
        assert len(repo.add(entries_for([event()], ["wh", "log"], db.clock()))) == 2
        assert (
            repo.add(entries_for([event()], ["wh"], db.clock())) == []
        )  # same change twice: no new row
    with db.read() as uow:
        assert OutboxRepository(uow.session).pending_count() == 2


def test_retries_are_recorded_and_survive_a_restart(migrated_db: Database) -> None:
    db = migrated_db
    clock = db.clock
    with db.write() as uow:
        OutboxRepository(uow.session).add(entries_for([event()], ["wh"], clock()))
    seen: list[str] = []
    worker = DeliveryWorker(
        unit_of_work=outbox_units(db),
        sinks={"wh": sink("wh", [503, 503], seen, clock)},
        clock=clock,
        rng=random.Random(0),
    )
    assert len(worker.run_once().rescheduled) == 1
    clock.advance(6.0)
    assert len(worker.run_once().rescheduled) == 1
    with db.read() as uow:
        row = uow.session.query(OutboxEvent).one()
        assert (row.attempts, row.last_status, row.delivered_at) == (2, 503, None)
        assert row.next_attempt_at.timestamp() >= clock() - 6.0 + 300.0 - 1e-6
    # "restart": a new Database and worker on the same URL; nothing is held in memory
    db2 = Database(db.url, clock=clock)
    try:
        clock.advance(400.0)
        worker2 = DeliveryWorker(
            unit_of_work=outbox_units(db2),
            sinks={"wh": sink("wh", [], seen, clock)},
            clock=clock,
            rng=random.Random(0),
        )
        assert len(worker2.run_once().delivered) == 1
        with db2.read() as uow:
            row = uow.session.query(OutboxEvent).one()
            assert row.attempts == 3 and row.delivered_at is not None and row.last_error is None
            assert OutboxRepository(uow.session).pending_count() == 0
    finally:
        db2.dispose()
    assert seen == ["a1.firing"] * 3


def test_a_claim_is_a_lease(migrated_db: Database) -> None:
    db = migrated_db
    with db.write() as uow:
        # two cameras: two lanes (within one lane only the oldest is ever claimed)
        OutboxRepository(uow.session).add(
            entries_for([event("a", "overhead"), event("b", "side")], ["wh"], db.clock())
        )
    with db.write() as uow:
        claimed = OutboxRepository(uow.session).claim_due(now=db.clock(), limit=1, lease_s=120.0)
        assert [e.event.id for e in claimed] == ["a.firing"]
        assert claimed[0].event == event(
            "a", "overhead"
        )  # the event round-trips through the payload column
    with db.write() as uow:
        repo = OutboxRepository(uow.session)
        assert [e.event.id for e in repo.claim_due(now=db.clock(), limit=10, lease_s=120.0)] == [
            "b.firing"
        ]
        assert repo.claim_due(now=db.clock() + 119.0, limit=10, lease_s=120.0) == []
        assert [
            e.event.id for e in repo.claim_due(now=db.clock() + 121.0, limit=10, lease_s=120.0)
        ] == ["a.firing", "b.firing"]


def test_410_disables_the_sink_until_re_enabled(migrated_db: Database) -> None:
    db = migrated_db
    clock = db.clock
    with db.write() as uow:
        OutboxRepository(uow.session).add(entries_for([event("a"), event("b")], ["wh"], clock()))
    seen: list[str] = []
    worker = DeliveryWorker(
        unit_of_work=outbox_units(db), sinks={"wh": sink("wh", [410], seen, clock)}, clock=clock
    )
    report = worker.run_once()
    assert report.disabled_sinks == ["wh"] and seen == ["a.firing"]
    with db.read() as uow:
        repo = OutboxRepository(uow.session)
        assert "410" in repo.disabled_sinks()["wh"]
        assert repo.pending_count() == 2  # a (which met the 410) and b are held, not dropped
    clock.advance(60.0)
    assert worker.run_once().delivered == []
    with db.write() as uow:
        assert OutboxRepository(uow.session).enable_sink("wh", now=clock()) == 2
    assert len(worker.run_once().delivered) == 2  # in their lane's order
    assert seen == ["a.firing", "a.firing", "b.firing"]


def test_two_daemons_on_postgresql_never_claim_the_same_entry(migrated_db: Database) -> None:
    db = migrated_db
    if db.dialect != "postgresql":
        pytest.skip("SQLite serialises writers with its lock; skip-locked claims are PostgreSQL's")
    with db.write() as uow:
        OutboxRepository(uow.session).add(
            entries_for([event(f"e{i}", f"cam-{i}") for i in range(4)], ["wh"], db.clock())
        )
    with db.write() as first:
        mine = OutboxRepository(first.session).claim_due(now=db.clock(), limit=2, lease_s=60.0)
        # the first claim's transaction is still open (its rows locked) while another daemon claims
        with db.write() as second:
            theirs = OutboxRepository(second.session).claim_due(
                now=db.clock(), limit=10, lease_s=60.0
            )
    assert len(mine) == 2 and len(theirs) == 2
    assert {e.id for e in mine}.isdisjoint({e.id for e in theirs})


CHILD = """
import base64, os, signal, sys
import httpx
from service.alerts.delivery import DeliveryWorker
from service.alerts.events import Links
from service.alerts.signing import WebhookSecret
from service.alerts.sinks import WebhookSink
from service.storage import Database
from service.storage.outbox import outbox_units

url, t = sys.argv[1], float(sys.argv[2])
db = Database(url, clock=lambda: t)

def handler(request):
    # the request is on the wire: the process dies before any answer is recorded
    os.kill(os.getpid(), signal.SIGKILL)

sink = WebhookSink(name="wh", url="http://rx/hook", secret=WebhookSecret.parse(sys.argv[3]),
                   links=Links(base_url="http://cw"), client=httpx.Client(transport=httpx.MockTransport(handler)),
                   clock=lambda: t)
DeliveryWorker(unit_of_work=outbox_units(db), sinks={"wh": sink}, clock=lambda: t, lease_s=120.0,
               time_budget_s=10.0).run_once()
"""


def test_kill_9_during_delivery_then_a_restart_delivers(migrated_db: Database) -> None:
    import subprocess
    import sys
    from pathlib import Path

    db = migrated_db
    clock = db.clock
    with db.write() as uow:
        OutboxRepository(uow.session).add(entries_for([event()], ["wh"], clock()))
    root = Path(__file__).resolve().parents[2]
    child = subprocess.run(
        [sys.executable, "-c", CHILD, db.url, str(clock()), SECRET],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert child.returncode == -9, child.stderr
    with db.read() as uow:
        row = uow.session.query(OutboxEvent).one()
        assert row.delivered_at is None and row.attempts == 0  # claimed, never answered
    seen: list[str] = []
    worker = DeliveryWorker(
        unit_of_work=outbox_units(db), sinks={"wh": sink("wh", [], seen, clock)}, clock=clock
    )
    assert worker.run_once().delivered == []  # the dead process's lease still holds
    clock.advance(120.0)
    assert len(worker.run_once().delivered) == 1 and seen == ["a1.firing"]


def test_alertmanager_re_send_reads_firing_and_recently_resolved_rows(
    migrated_db: Database,
) -> None:
    import json
    from datetime import UTC, datetime

    from storage_helpers import seed

    from service.alerts.delivery import resend_to_alertmanager
    from service.alerts.sinks import AlertmanagerSink
    from service.storage.outbox import alert_readers
    from service.storage.tables import Alert as AlertRow

    db = migrated_db
    seed(db)
    now = db.clock()

    def at(t: float) -> datetime:
        return datetime.fromtimestamp(t, UTC)

    with db.write() as uow:
        common: dict[str, Any] = dict(
            rig_id="arm-1", severity="warning", summary="s", detail={}, started_at=at(now - 3600)
        )
        uow.session.add_all(
            [
                AlertRow(
                    camera_id="overhead",
                    kind="fixed_tag_drift",
                    state="firing",
                    value=2.6,
                    threshold=2.0,
                    unit="mm",
                    episode_id="ep-1",
                    **common,
                ),
                AlertRow(camera_id=None, kind="recalibration_failed", state="firing", **common),
                AlertRow(
                    camera_id="wrist",
                    kind="temporal_offset",
                    state="resolved",
                    resolved_at=at(now - 60),
                    **common,
                ),
                AlertRow(
                    camera_id="side",
                    kind="camera_stale",
                    state="resolved",
                    resolved_at=at(now - 900),
                    **common,
                ),
            ]
        )
    bodies: list[Any] = []

    def am(req: httpx.Request) -> httpx.Response:
        bodies.append(json.loads(req.content))
        return httpx.Response(200)

    sink = AlertmanagerSink(
        name="am",
        url="http://am:9093",
        links=Links(base_url="http://cw"),
        client=httpx.Client(transport=httpx.MockTransport(am)),
        clock=db.clock,
    )
    out = resend_to_alertmanager({"am": sink}, alert_readers(db), db.clock)
    assert out["am"].kind.value == "delivered"
    got = [(a["labels"]["kind"], a["labels"].get("camera")) for a in bodies[0]]
    assert got == [
        ("fixed_tag_drift", "overhead"),
        ("recalibration_failed", None),
        ("temporal_offset", "wrist"),
    ]
