"""Episodes: idempotent start, conflicts, end, listing."""

from __future__ import annotations

import pytest
from storage_helpers import cameras, seed

from service.errors import BadInput, Conflict, NotFound
from service.storage import Database


def test_start_is_idempotent_and_conflicts_on_other_fields(migrated_db: Database) -> None:
    db = migrated_db
    rig = seed(db)
    with db.write() as uow:
        v1 = uow.calibrations.create(rig.id, cameras=cameras(rig))
        uow.calibrations.activate(rig.id, v1.id)
        first = uow.episodes.start(rig.id, "ep-1", 10.0)
    assert first.created and first.episode.calibration_version == v1.id
    with db.write() as uow:
        v2 = uow.calibrations.create(rig.id, cameras=cameras(rig, fx_scale=1.1))
        uow.calibrations.activate(rig.id, v2.id)
        again = uow.episodes.start(rig.id, "ep-1", 10.0)
    assert not again.created and again.episode == first.episode
    with db.write() as uow, pytest.raises(Conflict):
        uow.episodes.start(rig.id, "ep-1", 11.0)


def test_start_without_active_version_pins_nothing(migrated_db: Database) -> None:
    rig = seed(migrated_db)
    with migrated_db.write() as uow:
        assert uow.episodes.start(rig.id, "ep-0", 1.0).episode.calibration_version is None


def test_end_and_list(migrated_db: Database) -> None:
    db = migrated_db
    rig = seed(db)
    with db.write() as uow:
        for i in range(5):
            uow.episodes.start(rig.id, f"ep-{i}", 100.0 + i)
        ended = uow.episodes.end(rig.id, "ep-2", 150.0)
        assert ended.status == "analyzing" and ended.ended_at == 150.0
        assert uow.episodes.end(rig.id, "ep-2", 150.0) == ended
    with db.write() as uow, pytest.raises(Conflict):
        uow.episodes.end(rig.id, "ep-2", 151.0)
    with db.write() as uow, pytest.raises(BadInput):
        uow.episodes.end(rig.id, "ep-3", 50.0)
    with db.write() as uow, pytest.raises(NotFound):
        uow.episodes.end(rig.id, "nope", 50.0)
    with db.read() as uow:
        assert [e.episode_id for e in uow.episodes.recent(rig.id)] == [
            f"ep-{i}" for i in range(4, -1, -1)
        ]
        assert [e.episode_id for e in uow.episodes.recent(rig.id, since=103.0)] == ["ep-4", "ep-3"]
        assert len(uow.episodes.recent(rig.id, limit=2)) == 2
        assert uow.episodes.recent(rig.id, flagged=True) == []
        assert uow.episodes.metrics(uow.episodes.get(rig.id, "ep-1").pk) == []


def test_sync_marks_removed_cameras(migrated_db: Database) -> None:
    from storage_helpers import example_rig, rig_record

    rig = example_rig()
    rec = rig_record(rig)
    with migrated_db.write() as uow:
        uow.rigs.sync([rec])
        uow.rigs.sync([type(rec)(id=rec.id, robot_adapter="http", cameras=rec.cameras[:2])])
    with migrated_db.read() as uow:
        got = uow.rigs.require(rig.id)
        assert got.robot_adapter == "http"
        assert {c.camera_id: c.in_config for c in got.cameras} == {
            "wrist": True,
            "overhead": True,
            "side": False,
        }
