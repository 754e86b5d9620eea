"""Calibration versions: import, activate, roll back, active-at, and concurrent activations."""

from __future__ import annotations

import itertools
import threading

import numpy as np
import pytest
from sqlalchemy import func, select
from storage_helpers import cameras, seed

from service.errors import Conflict, NotFound
from service.storage import Database
from service.storage.tables import Activation, CalibrationVersion


def test_import_activate_rollback_pins_episodes(migrated_db: Database) -> None:
    db = migrated_db
    rig = seed(db)
    with db.write() as uow:
        v1 = uow.calibrations.create(rig.id, cameras=cameras(rig, fx_scale=1.0))
        v2 = uow.calibrations.create(rig.id, cameras=cameras(rig, fx_scale=1.01))
    assert v1.status == v2.status == "candidate"
    with db.write() as uow:
        assert uow.calibrations.active(rig.id) is None
        uow.calibrations.activate(rig.id, v1.id)
    db.clock.advance(10)
    with db.write() as uow:
        before = uow.episodes.start(rig.id, "ep-before", 100.0).episode
    db.clock.advance(10)
    with db.write() as uow:
        uow.calibrations.activate(rig.id, v2.id)
    db.clock.advance(10)
    with db.write() as uow:
        after = uow.episodes.start(rig.id, "ep-after", 200.0).episode
    assert before.calibration_version == v1.id
    assert after.calibration_version == v2.id

    db.clock.advance(10)
    with db.write() as uow:  # rollback: activate the older one again
        uow.calibrations.activate(rig.id, v1.id)
    with db.read() as uow:
        assert uow.calibrations.active(rig.id).id == v1.id
        assert uow.calibrations.get(rig.id, v2.id).status == "superseded"
        assert uow.episodes.get(rig.id, "ep-after").calibration_version == v2.id
        hist = uow.calibrations.history(rig.id)
        assert [v.id for v in hist] == [v2.id, v1.id]
        got = uow.calibrations.get(rig.id, v2.id).camera("wrist")
        want = cameras(rig, fx_scale=1.01)[0]
        np.testing.assert_array_equal(got.intrinsics.K, want.intrinsics.K)
        np.testing.assert_array_equal(got.T_parent_camera, want.T_parent_camera)
        assert uow.calibrations.get(rig.id, v1.id).created_at.tzinfo is not None


def test_active_at_answers_by_time(migrated_db: Database) -> None:
    db = migrated_db
    rig = seed(db)
    t0 = db.clock()
    with db.write() as uow:
        v1 = uow.calibrations.create(rig.id, cameras=cameras(rig))
        v2 = uow.calibrations.create(rig.id, cameras=cameras(rig, fx_scale=1.02))
        uow.calibrations.activate(rig.id, v1.id)
    db.clock.advance(100)
    with db.write() as uow:
        uow.calibrations.activate(rig.id, v2.id)
    db.clock.advance(100)
    with db.write() as uow:
        uow.calibrations.activate(rig.id, v1.id)
    with db.read() as uow:
        at = uow.calibrations.active_at
        assert at(rig.id, t0 - 1) is None
        assert at(rig.id, t0).id == v1.id
        assert at(rig.id, t0 + 50).id == v1.id
        assert at(rig.id, t0 + 100).id == v2.id
        assert at(rig.id, t0 + 150).id == v2.id
        assert at(rig.id, t0 + 250).id == v1.id


def test_unknown_rig_and_version_are_not_found(migrated_db: Database) -> None:
    rig = seed(migrated_db)
    with migrated_db.write() as uow, pytest.raises(NotFound):
        uow.calibrations.activate(rig.id, 999)
    with migrated_db.read() as uow, pytest.raises(NotFound):
        uow.calibrations.history("no-such-rig")


def test_a_rejected_version_cannot_be_activated(migrated_db: Database) -> None:
    rig = seed(migrated_db)
    with migrated_db.write() as uow:
        v = uow.calibrations.create(rig.id, cameras=cameras(rig), source="recalibration")
        uow.calibrations.reject(rig.id, v.id, validation={"passed": False})
    with migrated_db.write() as uow, pytest.raises(Conflict):
        uow.calibrations.activate(rig.id, v.id)


def test_the_database_refuses_two_active_versions(migrated_db: Database) -> None:
    from sqlalchemy.exc import IntegrityError

    rig = seed(migrated_db)
    with migrated_db.write() as uow:
        v1 = uow.calibrations.create(rig.id, cameras=cameras(rig))
        v2 = uow.calibrations.create(rig.id, cameras=cameras(rig))
        uow.calibrations.activate(rig.id, v1.id)
    with pytest.raises(IntegrityError), migrated_db.write() as uow:
        uow.session.get(CalibrationVersion, v2.id).status = "active"
        uow.session.flush()


def test_twenty_concurrent_activations_leave_one_active(migrated_db: Database) -> None:
    db = migrated_db
    rig = seed(db)
    with db.write() as uow:
        ids = [uow.calibrations.create(rig.id, cameras=cameras(rig)).id for _ in range(20)]
    barrier = threading.Barrier(20)
    errors: list[BaseException] = []

    def activate(vid: int) -> None:
        try:
            barrier.wait(timeout=30)
            with db.write() as uow:
                uow.calibrations.activate(rig.id, vid)
        except BaseException as e:  # collected and asserted below
            errors.append(e)

    threads = [threading.Thread(target=activate, args=(i,)) for i in ids]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert errors == []
    with db.read() as uow:
        n_active = uow.session.scalar(
            select(func.count()).where(
                CalibrationVersion.rig_id == rig.id, CalibrationVersion.status == "active"
            )
        )
        assert n_active == 1
        n_superseded = uow.session.scalar(
            select(func.count()).where(CalibrationVersion.status == "superseded")
        )
        assert n_superseded == 19
        # The activation log is a chain: each one names the version it replaced.
        log = uow.session.scalars(select(Activation).order_by(Activation.id)).all()
        assert len(log) == 20
        assert log[0].previous_id is None
        for prev, cur in itertools.pairwise(log):
            assert cur.previous_id == prev.version_id
        assert uow.calibrations.active(rig.id).id == log[-1].version_id
