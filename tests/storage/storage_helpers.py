"""Building blocks for storage tests: the example rig synced into a migrated database."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from service.calibration.model import CameraCalibration
from service.config import RigConfig, load_settings, nominal_cameras
from service.daemon import rig_record
from service.storage import Database

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"


def example_rig() -> RigConfig:
    return load_settings(EXAMPLE, {}).rigs[0]


def seed(db: Database) -> RigConfig:
    rig = example_rig()
    with db.write() as uow:
        uow.rigs.sync([rig_record(rig)])
    return rig


def cameras(rig: RigConfig, *, fx_scale: float = 1.0) -> list[CameraCalibration]:
    """The nominal cameras with focal lengths scaled: distinguishable versions."""
    out = []
    for c in nominal_cameras(rig):
        K = c.intrinsics.K.copy()
        K[0, 0] *= fx_scale
        K[1, 1] *= fx_scale
        intr = type(c.intrinsics)(
            model=c.intrinsics.model,
            width=c.intrinsics.width,
            height=c.intrinsics.height,
            K=K,
            dist=np.asarray(c.intrinsics.dist),
        )
        out.append(
            CameraCalibration(
                camera_id=c.camera_id,
                serial=c.serial,
                intrinsics=intr,
                parent=c.parent,
                T_parent_camera=c.T_parent_camera,
            )
        )
    return out
