"""Building blocks for recalibration tests: the example rig synced into a migrated database."""

from __future__ import annotations

from pathlib import Path

from service.config import RigConfig, load_settings
from service.daemon import rig_record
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
