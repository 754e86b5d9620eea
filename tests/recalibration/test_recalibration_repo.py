"""The runs' repository on SQLite and PostgreSQL: one unfinished run per rig, final states stick."""

from __future__ import annotations

import pytest
from recal_helpers import seed

from service.errors import NotFound, RunInProgress
from service.storage import Database
from service.storage.repos.recalibrations import RunFinished


def test_one_unfinished_run_per_rig_and_its_life(migrated_db: Database) -> None:
    db = migrated_db
    rig = seed(db)
    with db.write() as uow:
        run = uow.recalibrations.create(rig.id, reason="bumped", trigger="manual", poses_total=12)
    assert run.state == "queued" and run.kind == "recalibration"
    with pytest.raises(RunInProgress) as e, db.write() as uow:
        uow.recalibrations.create(rig.id, reason="again", trigger="manual", poses_total=12)
    assert e.value.code == "recalibration_running"
    assert e.value.details["run_id"] == run.id
    with db.write() as uow:
        moved = uow.recalibrations.advance(run.id, state="moving", poses_done=1)
    assert moved.started_at is not None and moved.poses_done == 1
    with db.write() as uow:
        done = uow.recalibrations.finish(run.id, state="failed", error={"code": "x"})
    assert done.finished and done.finished_at is not None
    with pytest.raises(RunFinished), db.write() as uow:
        uow.recalibrations.advance(run.id, state="solving")
    # the rig is free again; a validation run is a run of the same table
    with db.write() as uow:
        v = uow.recalibrations.create(
            rig.id, reason="check", trigger="manual", poses_total=20, kind="validation"
        )
    assert v.kind == "validation"
    with db.read() as uow:
        assert [r.id for r in uow.recalibrations.list(rig.id)] == [v.id, run.id]
        assert [r.id for r in uow.recalibrations.list(rig.id, kind="recalibration")] == [run.id]
        assert [r.id for r in uow.recalibrations.unfinished()] == [v.id]
        with pytest.raises(NotFound):
            uow.recalibrations.get(rig.id, 999)


def test_a_drift_run_remembers_its_alert(migrated_db: Database) -> None:
    db = migrated_db
    rig = seed(db)
    with db.write() as uow:
        run = uow.recalibrations.create(
            rig.id, reason="drift", trigger="drift", poses_total=12, alert_id="41"
        )
    with db.read() as uow:
        found = uow.recalibrations.for_alert(rig.id, "41")
        assert found is not None and found.id == run.id and found.alert_id == "41"
        assert uow.recalibrations.for_alert(rig.id, "42") is None
