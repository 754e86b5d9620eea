"""Validation runs on the simulated rig: the true rig passes; a 3 mm camera error or a 15 ms
clock offset fails naming the camera and the check; all within 5 minutes of robot time."""

from __future__ import annotations

import json

import numpy as np
import pytest
from recal_helpers import example_rig
from recal_sim import manager

from service.config import RigConfig
from service.recalibration.simrig import SimRig, make_sim_rig
from service.recalibration.validation_run import make_validator
from service.sim import ClockOffset, bump_camera
from service.storage import Database


def _rig(cameras: tuple[str, ...]) -> RigConfig:
    rig = example_rig()
    recal = rig.recalibration.model_copy(update={"frames_per_pose": 1})
    return rig.model_copy(
        update={"cameras": [c for c in rig.cameras if c.id in cameras], "recalibration": recal}
    )


def _validate(db: Database, sim: SimRig) -> dict:  # type: ignore[type-arg]
    mgr = manager(db, sim, validator=make_validator(track=sim.track))
    run = mgr.start(sim.rig.id, reason="check", kind="validation")
    with db.read() as uow:
        done = uow.recalibrations.get(sim.rig.id, run.id)
        active = uow.calibrations.active(sim.rig.id)
        reports = uow.recalibrations.reports(sim.rig.id)
    assert active is not None and [r.version_id for r in reports] == [active.id]
    assert done.validation == reports[0].report
    assert done.detail["robot_time_s"] < 300.0
    print(json.dumps({k: done.validation[k] for k in ("checks", "projection")}, indent=1))
    return {"run": done, "report": reports[0].report}


def test_the_true_rig_passes(sqlite_db: Database) -> None:
    sim = make_sim_rig(_rig(("wrist", "overhead", "side")), n_poses=12, pose_seed=3)
    out = _validate(sqlite_db, sim)
    assert out["run"].state == "succeeded", out["run"].error
    names = {(c["name"], c["camera_id"]) for c in out["report"]["checks"]}
    assert ("robot_projection_mean", "side") in names
    assert ("consistency_translation", "overhead/wrist") in names
    assert ("temporal_offset", "wrist") in names


def test_a_3_mm_camera_error_fails_naming_the_camera(sqlite_db: Database) -> None:
    # the side camera moved 3 mm sideways; its calibration did not
    bump = bump_camera("side", 0.0, [0.003, 0.0, 0.0], [0.0, 0.0, 0.0])
    sim = make_sim_rig(_rig(("wrist", "side")), n_poses=12, pose_seed=3, perturbations=(bump,))
    out = _validate(sqlite_db, sim)
    run = out["run"]
    assert run.state == "failed" and run.error["code"] == "validation_failed"
    failed = {(c["name"], c["camera_id"]) for c in out["report"]["checks"] if not c["passed"]}
    assert failed == {("robot_projection_mean", "side")}
    assert "robot_projection_mean of side" in run.error["message"]


def test_a_15_ms_clock_offset_fails_naming_the_camera(sqlite_db: Database) -> None:
    offset = ClockOffset(camera_id="wrist", offset_s=0.015, start_s=0.0)
    sim = make_sim_rig(_rig(("wrist",)), n_poses=12, pose_seed=3, perturbations=(offset,))
    out = _validate(sqlite_db, sim)
    run = out["run"]
    assert run.state == "failed"
    temporal = out["report"]["temporal"]["wrist"]
    assert temporal["offset_ms"] == pytest.approx(15.0, abs=2.0)
    failed = {(c["name"], c["camera_id"]) for c in out["report"]["checks"] if not c["passed"]}
    assert failed == {("temporal_offset", "wrist")}
    plot = temporal["plot"]
    assert len(plot["camera_t_s"]) >= 8 and len(plot["encoder_t_s"]) > 100
    assert np.isfinite(np.asarray(plot["camera_xyz_m"])).all()
