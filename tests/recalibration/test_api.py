"""The runs' HTTP surface: 202 + run_id, 409 while one runs, 404, 422, roles, the run object."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from fastapi.testclient import TestClient
from recal_helpers import EXAMPLE, seed

from service.api import create_app
from service.config import load_settings, nominal_cameras
from service.recalibration.collector import FrameCollectors
from service.recalibration.manager import Recalibrations
from service.robots import SimClock, SimRobot
from service.storage import Database

ADMIN = {"Authorization": "Bearer dev-admin-token"}
READ = {"Authorization": "Bearer dev-read-token"}


def test_start_follow_and_refuse(sqlite_db: Database, tmp_path: Path) -> None:
    settings = load_settings(EXAMPLE, {}).model_copy(update={"spool_dir": str(tmp_path)})
    rig = seed(sqlite_db, settings.rigs[0])
    with sqlite_db.write() as uow:
        v = uow.calibrations.create(rig.id, cameras=nominal_cameras(rig))
        uow.calibrations.activate(rig.id, v.id)
    kept: list[Callable[[], None]] = []
    app = create_app(settings=settings, db=sqlite_db)
    app.state.recalibrations = Recalibrations(
        db=sqlite_db,
        settings=settings,
        collectors=FrameCollectors(),
        robots={rig.id: SimRobot(clock=SimClock())},
        spawn=kept.append,
    )
    with TestClient(app) as c:
        assert c.post("/v1/rigs/arm-1/recalibrations", json={}).status_code == 401
        assert c.post("/v1/rigs/arm-1/recalibrations", json={}, headers=READ).status_code == 403
        bad = c.post("/v1/rigs/arm-1/recalibrations", json={"why": 1}, headers=ADMIN)
        assert bad.status_code == 422 and bad.json()["error"]["code"]
        assert c.post("/v1/rigs/arm-9/recalibrations", json={}, headers=ADMIN).status_code == 404
        r = c.post("/v1/rigs/arm-1/recalibrations", json={"reason": "api"}, headers=ADMIN)
        assert r.status_code == 202, r.text
        run = r.json()
        assert run["state"] == "queued" and run["trigger"] == "manual" and run["reason"] == "api"
        assert run["progress"] == {
            "poses_done": 0,
            "poses_total": len(rig.recalibration.poses),
            "fraction": 0.0,
            "eta_s": None,
        }
        assert r.headers["location"] == f"/v1/rigs/arm-1/recalibrations/{run['run_id']}"
        again = c.post("/v1/rigs/arm-1/validations", json={}, headers=ADMIN)
        assert again.status_code == 409
        assert again.json()["error"]["code"] == "recalibration_running"
        got = c.get(f"/v1/rigs/arm-1/recalibrations/{run['run_id']}", headers=READ).json()
        assert got["run_id"] == run["run_id"] and got["result_version"] is None
        listed = c.get("/v1/rigs/arm-1/recalibrations", headers=READ).json()["recalibrations"]
        assert [x["run_id"] for x in listed] == [run["run_id"]]
        assert c.get("/v1/rigs/arm-1/recalibrations/999", headers=READ).status_code == 404
        # a recalibration run is not found among the validations
        assert c.get(f"/v1/rigs/arm-1/validations/{run['run_id']}", headers=READ).status_code == 404
    assert len(kept) == 1
