"""Calibration: solvers, refinement, validation and file formats over the vision core."""

from service.calibration.model import (
    ID_PATTERN,
    PARENT_BASE,
    PARENT_EE,
    CameraCalibration,
    TagReference,
)

__all__ = ["ID_PATTERN", "PARENT_BASE", "PARENT_EE", "CameraCalibration", "TagReference"]
