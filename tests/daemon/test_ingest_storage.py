"""The ingest repositories on SQLite and PostgreSQL: frames, detections, robot states, metrics,
established references (shown in the version), and the status reads."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
from ingest_rig import RIG, calibration_body, tags
from sqlalchemy.exc import IntegrityError

from service.calibration.model import CameraCalibration, TagReference
from service.storage import CameraRecord, Database, RigRecord
from service.storage.repos.metrics import MetricIn

T0 = 1_765_000_000.0


def _setup(db: Database) -> tuple[int, int]:
    """The rig, an active version and a recording episode: (version id, episode pk)."""
    with db.write() as uow:
        uow.rigs.sync(
            [
                RigRecord(
                    id=RIG,
                    robot_adapter="none",
                    cameras=tuple(
                        CameraRecord(
                            camera_id=c,
                            serial="",
                            role=r,
                            parent=p,
                            width=640,
                            height=480,
                            model="pinhole",
                        )
                        for c, r, p in (("fixed", "fixed", "base"), ("wrist", "wrist", "ee"))
                    ),
                )
            ],
            now=uow.now(),
        )
        body = calibration_body()
        cams = []
        for c in body["cameras"]:
            c = dict(c)
            cams.append(CameraCalibration.from_json(c))
        v = uow.calibrations.create(RIG, cameras=cams)
        uow.calibrations.activate(RIG, v.id)
        ep = uow.episodes.start(RIG, "ep-1", T0).episode
    return v.id, ep.pk


def _now(db: Database) -> datetime:
    return datetime.fromtimestamp(db.clock(), UTC)


def test_frames_spool_index(migrated_db: Any) -> None:
    db: Database = migrated_db
    _, ep_pk = _setup(db)
    with db.write() as uow:
        a = uow.frames.add(
            rig_id=RIG,
            camera_id="fixed",
            frame_uid="u1",
            episode_pk=ep_pk,
            timestamp=T0 + 1,
            status="queued",
            spool_path="bench/fixed/a.png",
            media_type="image/png",
            received_at=uow.now(),
        )
        uow.frames.add(
            rig_id=RIG,
            camera_id="wrist",
            frame_uid="u2",
            episode_pk=None,
            timestamp=T0 + 2,
            status="queued",
            spool_path="bench/wrist/b.png",
            media_type="image/png",
            received_at=uow.now(),
        )
    with pytest.raises(IntegrityError), db.write() as uow:
        uow.frames.add(
            rig_id=RIG,
            camera_id="fixed",
            frame_uid="u1",
            episode_pk=None,
            timestamp=T0,
            status="queued",
            spool_path=None,
            media_type=None,
            received_at=uow.now(),
        )
    with db.read() as uow:
        assert uow.frames.queued() == [a, a + 1]
        assert uow.frames.count_queued(ep_pk) == 1
        got = uow.frames.by_uid(RIG, "u1")
        assert got is not None and got.pk == a and got.timestamp == T0 + 1
        assert uow.frames.episode_at(RIG, T0 + 5) is not None
        assert uow.frames.episode_at(RIG, T0 - 5) is None
        assert uow.frames.last_kept() == {(RIG, "fixed"): T0 + 1, (RIG, "wrist"): T0 + 2}
    with db.write() as uow:
        uow.frames.finish(a, now=uow.now())
        uow.frames.finish(a + 1, now=uow.now(), error="InvalidImage: broken", drop_image=True)
    with db.read() as uow:
        assert uow.frames.queued() == [] and uow.frames.count_queued(ep_pk) == 0
        assert uow.frames.images_of_episode(ep_pk) == [(a, "bench/fixed/a.png")]
        assert uow.frames.spool_paths() == ["bench/fixed/a.png"]
        assert uow.frames.expired_images(_now(db) + timedelta(seconds=1)) == [
            (a, "bench/fixed/a.png")
        ]
        assert set(uow.frames.last_frames(RIG)) == {"fixed", "wrist"}


def test_detections_states_metrics_and_references(migrated_db: Any) -> None:
    db: Database = migrated_db
    version_id, ep_pk = _setup(db)
    with db.write() as uow:
        pk = uow.frames.add(
            rig_id=RIG,
            camera_id="fixed",
            frame_uid="u1",
            episode_pk=ep_pk,
            timestamp=T0 + 1,
            status="queued",
            spool_path=None,
            media_type=None,
            received_at=uow.now(),
        )
        uow.detections.add(
            frame_pk=pk,
            rig_id=RIG,
            camera_id="fixed",
            episode_pk=ep_pk,
            timestamp=T0 + 1,
            data={"tags": [], "led": 12.5},
            now=uow.now(),
        )
        T = np.tile(np.eye(4), (5, 1, 1))
        T[:, 0, 3] = np.arange(5) * 0.1
        n = uow.robot_states.add_many(
            RIG,
            [
                {
                    "timestamp": T0 + k,
                    "T_base_ee": T[k].tolist(),
                    "links": None,
                    "episode_pk": ep_pk,
                }
                for k in range(5)
            ],
        )
        assert n == 5
    with db.read() as uow:
        (det,) = uow.detections.of_episode(ep_pk)
        assert det.data == {"tags": [], "led": 12.5}
        t, got = uow.robot_states.between(RIG, T0 + 1, T0 + 3)
        assert t.tolist() == [T0 + 1, T0 + 2, T0 + 3] and np.allclose(got, T[1:4])
        near = uow.robot_states.nearest(RIG, T0 + 2.02, 0.05)
        assert near is not None and np.allclose(near, T[2])
        assert uow.robot_states.nearest(RIG, T0 + 2.5, 0.05) is None

    metric = MetricIn(
        camera_id="fixed",
        kind="fixed_tag_drift_mm",
        value=0.4,
        unit="mm",
        threshold=2.0,
        flagged=False,
        n_samples=10,
        detail={"worst_tag": 1},
    )
    ref = TagReference(tag_id=0, camera_id="fixed", T_base_tag=tags()[0].T_parent_tag, n_frames=9)
    rig_ref = TagReference(tag_id=0, camera_id=None, T_base_tag=tags()[0].T_parent_tag)
    with db.write() as uow:
        assert uow.metrics.lock_episode(ep_pk) == "recording"
        uow.metrics.record(
            rig_id=RIG,
            episode_pk=ep_pk,
            version_id=version_id,
            metrics=[metric],
            status="ok",
            flagged=False,
            timestamp=T0 + 10,
            now=uow.now(),
        )
        assert (
            uow.metrics.add_references(
                rig_id=RIG,
                version_id=version_id,
                references=[ref, rig_ref],
                episode_pk=ep_pk,
                now=uow.now(),
            )
            == 2
        )
        # kept once: a second establishment of the same (tag, camera) is ignored
        assert (
            uow.metrics.add_references(
                rig_id=RIG, version_id=version_id, references=[ref], episode_pk=ep_pk, now=uow.now()
            )
            == 0
        )
    with db.read() as uow:
        ep = uow.episodes.get(RIG, "ep-1")
        assert ep.status == "ok" and not ep.flagged
        (p,) = uow.metrics.series(RIG, camera_id="fixed", kind="fixed_tag_drift_mm")
        assert p.episode_id == "ep-1" and p.value == 0.4 and p.timestamp == T0 + 10
        assert uow.metrics.series(RIG, since=T0 + 11) == []
        assert [m.kind for m in uow.metrics.latest(RIG)["fixed"]] == ["fixed_tag_drift_mm"]
        assert uow.metrics.history(
            RIG,
            version_id=version_id,
            camera_id="fixed",
            kind="fixed_tag_drift_mm",
            before_pk=ep_pk + 1,
            limit=5,
        ) == [0.4]
        # the version shows the references established for it; its row is unchanged
        v = uow.calibrations.get(RIG, version_id)
        got_refs = {(r.tag_id, r.camera_id): r for r in v.tag_references}
        assert set(got_refs) == {(0, "fixed"), (0, None)}
        assert got_refs[(0, "fixed")].n_frames == 9
        assert np.allclose(got_refs[(0, "fixed")].T_base_tag, ref.T_base_tag)
        assert uow.status.running_recalibration(RIG) is None
    # retention: states and detections by when they were stored, whatever the robot clock's
    # epoch (a robot that counts from boot, or reboots)
    with db.write() as uow:
        assert uow.robot_states.delete_received_before(_now(db) - timedelta(days=1)) == 0
        assert uow.robot_states.delete_received_before(_now(db) + timedelta(seconds=1)) == 5
        assert uow.detections.delete_before(_now(db) - timedelta(days=1)) == 0
        assert uow.detections.delete_before(_now(db) + timedelta(seconds=1)) == 1
