"""Drift starts exactly one run per firing alert; schedule_cron fires at its time (injected clock)."""

from __future__ import annotations

from datetime import UTC, datetime

from recal_helpers import Deferred, fire, manager

from service.alerts.rules import AlertKind
from service.daemon.scheduler import ManualScheduler
from service.recalibration.manager import Recalibrations
from service.storage import Database


def _manager(db: Database, spawn: Deferred, **recal: object) -> Recalibrations:
    """The example rig's manager; unarmed-safe runs are tested in test_arming (so off here)."""
    recal.setdefault("require_armed", False)
    return manager(db, spawn, **recal)


def _end(db: Database, run_id: int) -> None:
    with db.write() as uow:
        uow.recalibrations.finish(run_id, state="failed", error={"code": "x", "message": "x"})


def test_drift_starts_exactly_one_run_per_firing_alert(sqlite_db: Database) -> None:
    spawn = Deferred()
    mgr = _manager(sqlite_db, spawn, auto_on_drift=True)
    assert mgr.check_drift() == []
    a1 = fire(sqlite_db, "overhead", AlertKind.FIXED_TAG_DRIFT)
    first = mgr.check_drift()
    assert [r.alert_id for r in first] == [a1] and first[0].trigger == "drift"
    assert mgr.check_drift() == []  # the run is still going
    _end(sqlite_db, first[0].id)
    assert mgr.check_drift() == []  # the alert still fires, but it has had its run
    a2 = fire(sqlite_db, "wrist", AlertKind.WRIST_KINEMATIC_DRIFT)
    second = mgr.check_drift()
    assert [r.alert_id for r in second] == [a2]
    _end(sqlite_db, second[0].id)
    assert mgr.check_drift() == []
    with sqlite_db.read() as uow:
        assert len(uow.recalibrations.list("arm-1")) == 2
    assert len(spawn.jobs) == 2


def test_no_drift_runs_without_auto_on_drift(sqlite_db: Database) -> None:
    mgr = _manager(sqlite_db, Deferred(), auto_on_drift=False)
    fire(sqlite_db, "overhead", AlertKind.FIXED_TAG_DRIFT)
    assert mgr.check_drift() == []


def test_schedule_cron_fires_at_the_configured_time(sqlite_db: Database) -> None:
    spawn = Deferred()
    mgr = _manager(sqlite_db, spawn, schedule_cron="0 6 * * *", auto_on_drift=False)
    now = [datetime(2026, 12, 14, 5, 59, 0, tzinfo=UTC).timestamp()]
    jobs = ManualScheduler(lambda: now[0])
    mgr.install(jobs)
    jobs.start()
    assert "recalibration-schedule-arm-1" in jobs.job_ids()
    now[0] += 59.0  # 05:59:59
    jobs.run_due()
    with sqlite_db.read() as uow:
        assert uow.recalibrations.list("arm-1") == []
    now[0] += 1.0  # 06:00:00
    jobs.run_due()
    with sqlite_db.read() as uow:
        runs = uow.recalibrations.list("arm-1")
    assert [(r.trigger, r.state) for r in runs] == [("schedule", "queued")]
    # the next day at 06:00 again, not before
    _end(sqlite_db, runs[0].id)
    now[0] += 86_399.0
    jobs.run_due()
    with sqlite_db.read() as uow:
        assert len(uow.recalibrations.list("arm-1")) == 1
    now[0] += 1.0
    jobs.run_due()
    with sqlite_db.read() as uow:
        assert len(uow.recalibrations.list("arm-1")) == 2
