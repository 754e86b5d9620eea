"""Safe robot (issue 14, finding 12): with ``recalibration.require_armed`` an automatic run waits
as ``waiting_for_arm`` until an operator arms the rig and no episode records; a manual run does
not wait. On SQLite and PostgreSQL (the arm and the waiting state are stored)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from recal_helpers import EXAMPLE, Deferred, example_rig, fire, manager, seed

from service.api import create_app
from service.config import RobotConfig, load_settings, nominal_cameras
from service.config.models import RecalibrationConfig, requires_arm
from service.recalibration.collector import FrameCollectors
from service.recalibration.manager import Recalibrations
from service.robots import SimClock, SimRobot
from service.storage import Database

ADMIN = {"Authorization": "Bearer dev-admin-token"}
READ = {"Authorization": "Bearer dev-read-token"}


def _manager(db: Database, spawn: Deferred, **recal: object) -> Recalibrations:
    recal.setdefault("auto_on_drift", True)
    assert example_rig().recalibration.require_armed is True  # the example's default
    return manager(db, spawn, **recal)


def _state(db: Database, run_id: int) -> str:
    with db.read() as uow:
        return uow.recalibrations.get("arm-1", run_id).state


def test_a_drift_run_waits_unarmed_and_while_an_episode_records(migrated_db: Any) -> None:
    db: Database = migrated_db
    spawn = Deferred()
    mgr = _manager(db, spawn)
    alert = fire(db)
    [run] = mgr.check_drift()
    assert run.state == "waiting_for_arm" and run.alert_id == alert and run.trigger == "drift"
    assert spawn.jobs == []  # the robot is not touched
    assert mgr.poll() == [] and mgr.check_drift() == []  # one waiting run per alert, no start
    assert mgr.arm_status("arm-1")["held"] == "not_armed"
    # an episode records: arming does not start the run
    with db.write() as uow:
        uow.episodes.start("arm-1", "ep-1", db.clock())
    arm = mgr.arm("arm-1", 3600.0)
    assert arm.armed and arm.armed_until is not None
    assert arm.armed_until.timestamp() == pytest.approx(db.clock() + 3600.0)
    assert _state(db, run.id) == "waiting_for_arm" and spawn.jobs == []
    status = mgr.arm_status("arm-1")
    assert status["held"] == "episode_recording" and status["recording_episodes"] == ["ep-1"]
    assert status["waiting_run"] == run.id
    assert mgr.poll() == []
    # the episode ends: the next poll starts the run by itself
    with db.write() as uow:
        uow.episodes.end("arm-1", "ep-1", db.clock() + 10.0)
    [released] = mgr.poll()
    assert released.id == run.id and released.state == "queued"
    assert _state(db, run.id) == "queued" and len(spawn.jobs) == 1
    assert mgr.poll() == []  # started once


def test_arming_an_idle_rig_starts_the_waiting_run_at_once(migrated_db: Any) -> None:
    db: Database = migrated_db
    spawn = Deferred()
    mgr = _manager(db, spawn, auto_on_drift=False)
    run = mgr.scheduled("arm-1")
    assert run is not None and run.trigger == "schedule" and run.state == "waiting_for_arm"
    assert mgr.scheduled("arm-1") is None  # the waiting run holds the rig's slot
    assert spawn.jobs == []
    mgr.arm("arm-1", 60.0)
    assert _state(db, run.id) == "queued" and len(spawn.jobs) == 1


def test_an_arm_expires_and_zero_disarms(migrated_db: Any) -> None:
    db: Database = migrated_db
    clock = db.clock
    spawn = Deferred()
    mgr = _manager(db, spawn)
    mgr.arm("arm-1", 60.0)
    assert mgr.arm_status("arm-1")["armed"] is True
    clock.advance(60.5)  # type: ignore[attr-defined]
    assert mgr.arm_status("arm-1")["armed"] is False
    fire(db)
    [run] = mgr.check_drift()  # the alert fires after the arm ran out: the run waits
    assert run.state == "waiting_for_arm" and mgr.poll() == [] and spawn.jobs == []
    mgr.arm("arm-1", 600.0)
    assert _state(db, run.id) == "queued"
    assert mgr.arm("arm-1", 0.0).armed is False
    assert mgr.arm_status("arm-1") | {"waiting_run": None} == {
        "rig_id": "arm-1", "require_armed": True, "armed": False, "armed_at": None,
        "armed_until": None, "recording_episodes": [], "held": "not_armed", "waiting_run": None,
    }  # fmt: skip


def test_a_manual_run_is_unchanged_and_replaces_a_waiting_one(migrated_db: Any) -> None:
    db: Database = migrated_db
    spawn = Deferred()
    mgr = _manager(db, spawn)
    fire(db)
    [waiting] = mgr.check_drift()
    assert waiting.state == "waiting_for_arm"
    manual = mgr.start("arm-1", reason="operator", trigger="manual")  # unarmed
    assert manual.state == "queued" and len(spawn.jobs) == 1
    with db.read() as uow:
        old = uow.recalibrations.get("arm-1", waiting.id)
    assert old.state == "interrupted" and old.error is not None
    assert old.error["code"] == "superseded"
    assert mgr.check_drift() == []  # the manual recalibration answers that alert


def test_a_restart_keeps_a_waiting_run_waiting(migrated_db: Any) -> None:
    db: Database = migrated_db
    mgr = _manager(db, Deferred())
    fire(db)
    [run] = mgr.check_drift()
    again = _manager(db, Deferred())
    assert again.recover() == []
    assert _state(db, run.id) == "waiting_for_arm"


def test_require_armed_default_is_true_for_a_real_robot_only() -> None:
    http = RobotConfig(adapter="http", base_url="http://127.0.0.1:9100")
    assert requires_arm(RecalibrationConfig(), http) is True
    assert requires_arm(RecalibrationConfig(), RobotConfig(adapter="sim")) is False
    assert requires_arm(RecalibrationConfig(require_armed=False), http) is False
    assert requires_arm(RecalibrationConfig(require_armed=True), RobotConfig()) is True


def test_the_arm_endpoint_and_the_status_show_waiting_for_arm(
    migrated_db: Any, tmp_path: Path
) -> None:
    db: Database = migrated_db
    settings = load_settings(EXAMPLE, {}).model_copy(update={"spool_dir": str(tmp_path)})
    rig = seed(db, settings.rigs[0])
    with db.write() as uow:
        v = uow.calibrations.create(rig.id, cameras=nominal_cameras(rig))
        uow.calibrations.activate(rig.id, v.id)
    spawn = Deferred()
    app = create_app(settings=settings, db=db)
    mgr = Recalibrations(
        db=db, settings=settings, collectors=FrameCollectors(),
        robots={rig.id: SimRobot(clock=SimClock())}, spawn=spawn,
    )  # fmt: skip
    app.state.recalibrations = mgr
    url = "/v1/rigs/arm-1/recalibrations/arm"
    with TestClient(app) as c:
        run = mgr.scheduled("arm-1")
        assert run is not None
        got = c.get(f"/v1/rigs/arm-1/recalibrations/{run.id}", headers=READ).json()
        assert got["state"] == "waiting_for_arm" and got["trigger"] == "schedule"
        st = c.get("/v1/status", headers=READ).json()
        [mine] = [r for r in st["rigs"] if r["rig_id"] == "arm-1"]
        assert mine["recalibration"]["state"] == "waiting_for_arm"
        page = c.get("/", headers={**READ, "Accept": "text/html"})
        assert page.status_code == 200 and "Recalibration waiting for arm" in page.text
        before = c.get(url, headers=READ).json()
        assert before["armed"] is False and before["waiting_run"] == run.id
        # roles and bad input
        assert c.post(url, json={"for_s": 3600}).status_code == 401
        assert c.post(url, json={"for_s": 3600}, headers=READ).status_code == 403
        for bad in ({"for_s": -1}, {"for_s": "3600"}, {"for_s": 1e9}, {}, {"for_s": 1, "x": 1}):
            r = c.post(url, json=bad, headers=ADMIN)
            assert r.status_code == 422, (bad, r.text)
            assert r.json()["error"]["code"]
        assert (
            c.post(
                "/v1/rigs/arm-9/recalibrations/arm", json={"for_s": 1}, headers=ADMIN
            ).status_code
            == 404
        )
        assert spawn.jobs == []
        r = c.post(url, json={"for_s": 3600}, headers=ADMIN)
        assert r.status_code == 200, r.text
        armed = r.json()
        assert armed["armed"] is True and armed["require_armed"] is True
        assert armed["armed_until"].endswith("Z") and armed["waiting_run"] is None
        assert len(spawn.jobs) == 1  # the waiting run started at once
        got = c.get(f"/v1/rigs/arm-1/recalibrations/{run.id}", headers=READ).json()
        assert got["state"] == "queued"
        off = c.delete(url, headers=ADMIN)
        assert off.status_code == 200 and off.json()["armed"] is False
        assert c.delete(url, headers=READ).status_code == 403
