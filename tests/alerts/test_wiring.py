"""Alerts recorded in the transaction of their cause (service.alerts.episode_alerts), on SQLite
and PostgreSQL: rows, outbox entries per sink, the activation hook, rig events."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest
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
from service.config import load_settings, nominal_cameras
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
