"""Recalibration runs on the simulated tabletop rig (640x480 renders, simulated robot time)."""

from __future__ import annotations

import numpy as np
from recal_helpers import example_rig, seed

from service.config import Settings
from service.geometry import invert, rotation_angle_rad
from service.recalibration.manager import Recalibrations
from service.recalibration.simrig import SimRig, make_sim_rig
from service.sim import bump_camera, slip_mount
from service.storage import Database


def inline(work):  # type: ignore[no-untyped-def]
    work()


def setup(db: Database, sim: SimRig) -> Recalibrations:
    seed(db, sim.rig)
    with db.write() as uow:
        v = uow.calibrations.create(sim.rig.id, cameras=sim.nominal)
        uow.calibrations.activate(sim.rig.id, v.id)
    settings = Settings(rigs=[sim.rig])
    return Recalibrations(
        db=db,
        settings=settings,
        collectors=sim.collectors,
        robots={sim.rig.id: sim.robot},
        clock=sim.clock,
        spawn=inline,
    )


BUMP = (
    bump_camera("overhead", 0.0, [0.004, -0.003, 0.0], np.radians([0.3, 0.0, 0.0])),
    slip_mount("wrist", 0.0, 1.0, [0.0, 0.004, 0.0], [0.0, 0.0, 0.0]),
)


def test_bumped_rig_recalibrates_to_the_new_truth(sqlite_db: Database) -> None:
    db = sqlite_db
    sim = make_sim_rig(example_rig(), n_poses=20, holdout=5, perturbations=BUMP, pose_seed=3)
    mgr = setup(db, sim)
    with db.read() as uow:
        old = uow.calibrations.active(sim.rig.id)
    run = mgr.start(sim.rig.id, reason="overhead bumped")
    with db.read() as uow:
        done = uow.recalibrations.get(sim.rig.id, run.id)
        active = uow.calibrations.active(sim.rig.id)
    assert done.state == "succeeded", done.error
    assert active is not None and old is not None
    assert active.id == done.result_version_id != old.id
    assert active.source == "recalibration" and active.tag_references == ()
    truth = {c.camera_id: c for c in sim.truth()}
    for cam in active.cameras:
        T_true = truth[cam.camera_id].T_parent_camera
        d = invert(T_true) @ cam.T_parent_camera
        dt_mm = float(np.linalg.norm(d[:3, 3])) * 1000
        dr_deg = float(np.degrees(rotation_angle_rad(np.eye(3), d[:3, :3])))
        assert dt_mm < 0.5, cam.camera_id
        assert dr_deg < 0.05, cam.camera_id
    assert done.detail["robot_time_s"] < 900
    # the side camera cannot read the board 1.1 m away at a grazing angle: the ee tag solves it
    assert done.validation["solve"]["method"] == {
        "wrist": "board",
        "overhead": "board+ee_tag",
        "side": "ee_tag",
    }
    # the next episode pins the new version
    with db.write() as uow:
        ep = uow.episodes.start(sim.rig.id, "ep-after-recal", sim.clock.now()).episode
    assert ep.calibration_version == active.id
    # nothing fires: the success notice is born resolved
    with db.read() as uow:
        alerts = uow.alerts.list_by(rig_id=sim.rig.id)
        firing = uow.alerts.firing(sim.rig.id)
    assert [a.alert.kind.value for a in alerts] == ["recalibration_succeeded"] and firing == []
