"""Building blocks for recalibration tests: the example rig synced into a migrated database."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from service.alerts.rules import Alert, AlertKind, Severity
from service.config import RigConfig, Settings, load_settings
from service.daemon import rig_record
from service.recalibration.collector import FrameCollectors
from service.recalibration.manager import Recalibrations
from service.robots import SimClock, SimRobot
from service.storage import Database

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "config" / "example.yaml"


def example_rig() -> RigConfig:
    return load_settings(EXAMPLE, {}).rigs[0]


def seed(db: Database, rig: RigConfig | None = None) -> RigConfig:
    rig = rig or example_rig()
    with db.write() as uow:
        uow.rigs.sync([rig_record(rig)])
    return rig


class Deferred:
    """A spawn that keeps the work instead of running it (a started run stays queued; ``jobs``
    counts the starts)."""

    def __init__(self) -> None:
        self.jobs: list[Callable[[], None]] = []

    def __call__(self, work: Callable[[], None]) -> None:
        self.jobs.append(work)


def manager(db: Database, spawn: Deferred, **recal: object) -> Recalibrations:
    """The example rig's manager (simulated robot and clock), its ``recalibration`` settings
    updated with ``recal``; the rig is seeded into ``db``."""
    rig = example_rig()
    rig = rig.model_copy(update={"recalibration": rig.recalibration.model_copy(update=recal)})
    seed(db, rig)
    return Recalibrations(
        db=db,
        settings=Settings(rigs=[rig]),
        collectors=FrameCollectors(),
        robots={rig.id: SimRobot(clock=SimClock())},
        clock=SimClock(),
        spawn=spawn,
    )


def fire(
    db: Database, camera_id: str = "overhead", kind: AlertKind = AlertKind.FIXED_TAG_DRIFT
) -> str:
    """Store a firing warning of ``kind`` on arm-1's ``camera_id``; returns its id."""
    with db.write() as uow:
        a = uow.alerts.add(
            Alert(
                id="new", rig_id="arm-1", camera_id=camera_id, kind=kind,
                severity=Severity.WARNING, summary=f"{camera_id} drifted", started_at=db.clock(),
            )
        )  # fmt: skip
    return a.id
