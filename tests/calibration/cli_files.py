"""Input files for the ``calwatch calibrate`` CLI tests: a board file and a camera file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from service.calibration.formats import to_calwatch_yaml
from service.calibration.model import CameraCalibration
from service.vision.camera import CameraModel
from service.vision.targets import CharucoSpec


def write_board(path: Path, spec: CharucoSpec) -> Path:
    """``spec`` as a ``--board`` file (lengths in metres); returns ``path``."""
    path.write_text(
        yaml.safe_dump(
            {
                "squares_x": spec.squares_x,
                "squares_y": spec.squares_y,
                "square_length": spec.square_length_m,
                "marker_length": spec.marker_length_m,
                "dictionary": spec.dictionary,
            }
        )
    )
    return path


def write_camera(path: Path, camera_id: str, intrinsics: CameraModel, parent: str) -> Path:
    """A calwatch-YAML camera of ``intrinsics`` at the identity on ``parent`` (no serial), as an
    ``--intrinsics`` file; returns ``path``."""
    path.write_text(
        to_calwatch_yaml(
            CameraCalibration(
                camera_id=camera_id,
                serial="",
                intrinsics=intrinsics,
                parent=parent,
                T_parent_camera=np.eye(4),
            )
        )
    )
    return path
