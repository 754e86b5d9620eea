"""Simulated rigs wired to a Recalibrations manager that runs inline (for the run tests)."""

from __future__ import annotations

from collections.abc import Callable

from recal_helpers import example_rig, seed

from service.config import RigConfig, Settings
from service.recalibration.manager import Recalibrations
from service.recalibration.simrig import SimRig, make_sim_rig
from service.storage import Database


def inline(work: Callable[[], None]) -> None:
    work()


def wrist_only(rig: RigConfig) -> RigConfig:
    """The example rig with only its wrist camera (fast: 640x480 renders only)."""
    return rig.model_copy(update={"cameras": [c for c in rig.cameras if c.id == "wrist"]})


def manager(db: Database, sim: SimRig, **kw: object) -> Recalibrations:
    """Seed ``sim``'s rig with its true calibration active and a manager over it."""
    seed(db, sim.rig)
    with db.write() as uow:
        v = uow.calibrations.create(sim.rig.id, cameras=sim.nominal)
        uow.calibrations.activate(sim.rig.id, v.id)
    return Recalibrations(
        db=db,
        settings=Settings(rigs=[sim.rig]),
        collectors=sim.collectors,
        robots={sim.rig.id: sim.robot},
        clock=sim.clock,
        spawn=inline,
        **kw,  # type: ignore[arg-type]
    )


def wrist_sim(**kw: object) -> SimRig:
    return make_sim_rig(wrist_only(example_rig()), **kw)  # type: ignore[arg-type]
