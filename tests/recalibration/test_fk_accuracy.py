"""The rig's configured FK accuracy (robot.fk_accuracy_mm/deg) reaches the recalibration solve."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import ServiceClock
from recal_helpers import example_rig
from recal_sim import manager, wrist_only

from service.config import RigConfig
from service.config.models import RobotConfig
from service.recalibration.simrig import make_sim_rig
from service.storage import Database, upgrade


def _with_fk(rig: RigConfig, mm: float, deg: float) -> RigConfig:
    robot = rig.robot.model_copy(update={"fk_accuracy_mm": mm, "fk_accuracy_deg": deg})
    return rig.model_copy(update={"robot": robot})


def _wrist_sigma_mm(path: Path, mm: float, deg: float) -> float:
    db = Database(f"sqlite:///{path}", clock=ServiceClock())
    upgrade(db.engine)
    try:
        rig = _with_fk(wrist_only(example_rig()), mm, deg)
        sim = make_sim_rig(rig, n_poses=10, holdout=2)
        mgr = manager(db, sim)
        run = mgr.start(sim.rig.id, reason="fk accuracy")
        with db.read() as uow:
            done = uow.recalibrations.get(sim.rig.id, run.id)
    finally:
        db.dispose()
    assert done.state == "succeeded", done.error
    sigma = done.validation["solve"]["uncertainty"]["wrist"]
    return float(np.linalg.norm(sigma["translation_mm"]))


def test_a_less_accurate_robot_widens_the_mounting_1_sigma(tmp_path: Path) -> None:
    tight = _wrist_sigma_mm(tmp_path / "a.db", 0.1, 0.01)
    loose = _wrist_sigma_mm(tmp_path / "b.db", 2.0, 0.2)
    assert loose > 2 * tight, (tight, loose)


def test_fk_accuracy_must_be_positive() -> None:
    with pytest.raises(ValueError, match="fk_accuracy_mm"):
        RobotConfig.model_validate({"adapter": "sim", "fk_accuracy_mm": -1})
