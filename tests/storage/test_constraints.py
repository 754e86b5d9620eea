"""What the database itself holds for later issues: one firing alert, one unfinished run."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from sqlalchemy.exc import IntegrityError
from storage_helpers import seed

from service.storage import Database
from service.storage.tables import Alert, RecalibrationRun

NOW = datetime(2026, 1, 1, tzinfo=UTC)


def alert(camera_id: str | None, state: str = "firing") -> Alert:
    return Alert(
        rig_id="arm-1",
        camera_id=camera_id,
        kind="fixed_tag_drift",
        state=state,
        severity="warning",
        summary="drift",
        started_at=NOW,
        detail={},
    )


def run(state: str) -> RecalibrationRun:
    return RecalibrationRun(rig_id="arm-1", trigger="manual", state=state, created_at=NOW)


@pytest.mark.parametrize("camera_id", ["overhead", None])
def test_one_firing_alert_per_rig_camera_kind(migrated_db: Database, camera_id) -> None:
    seed(migrated_db)
    with migrated_db.write() as uow:
        uow.session.add_all([alert(camera_id), alert(camera_id, "resolved"), alert("side")])
    with pytest.raises(IntegrityError), migrated_db.write() as uow:
        uow.session.add(alert(camera_id))
        uow.session.flush()


def test_one_unfinished_recalibration_run_per_rig(migrated_db: Database) -> None:
    seed(migrated_db)
    with migrated_db.write() as uow:
        uow.session.add_all([run("failed"), run("succeeded"), run("capturing")])
    with pytest.raises(IntegrityError), migrated_db.write() as uow:
        uow.session.add(run("queued"))
        uow.session.flush()
    with migrated_db.write() as uow:
        r = uow.session.query(RecalibrationRun).filter_by(state="capturing").one()
        r.state = "interrupted"
        uow.session.flush()
        uow.session.add(run("queued"))


def test_timestamps_come_back_as_aware_utc(migrated_db: Database) -> None:
    seed(migrated_db)
    with migrated_db.write() as uow:
        uow.session.add(alert("wrist"))
    with migrated_db.read() as uow:
        got = uow.session.query(Alert).one().started_at
    assert got == NOW and got.tzinfo is not None
