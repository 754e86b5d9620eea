"""Calibration: solvers, refinement, validation and file formats over the vision core."""

from service.calibration.formats import (
    FORMATS,
    InvalidCalibrationFile,
    detect_format,
    dump_camera,
    from_calwatch_yaml,
    from_opencv_yaml,
    from_ros_yaml,
    load_camera_file,
    to_calwatch_yaml,
    to_opencv_yaml,
    to_ros_yaml,
)
from service.calibration.handeye import (
    METHODS,
    DegenerateHandEye,
    HandEyeResult,
    calibrate_handeye,
)
from service.calibration.intrinsics import (
    IntrinsicsConfig,
    IntrinsicsResult,
    NotEnoughViews,
    calibrate_intrinsics,
)
from service.calibration.model import (
    ID_PATTERN,
    PARENT_BASE,
    PARENT_EE,
    CameraCalibration,
    TagReference,
)
from service.calibration.rig import RigCamera, RigSolution, RigView, solve_rig
from service.calibration.stereo import StereoResult, square_length_check, stereo_calibrate
from service.calibration.validation import (
    ValidationReport,
    ValidationThresholds,
    validate_rig,
)

__all__ = [
    "FORMATS",
    "ID_PATTERN",
    "METHODS",
    "PARENT_BASE",
    "PARENT_EE",
    "CameraCalibration",
    "DegenerateHandEye",
    "HandEyeResult",
    "IntrinsicsConfig",
    "IntrinsicsResult",
    "InvalidCalibrationFile",
    "NotEnoughViews",
    "RigCamera",
    "RigSolution",
    "RigView",
    "StereoResult",
    "TagReference",
    "ValidationReport",
    "ValidationThresholds",
    "calibrate_handeye",
    "calibrate_intrinsics",
    "detect_format",
    "dump_camera",
    "from_calwatch_yaml",
    "from_opencv_yaml",
    "from_ros_yaml",
    "load_camera_file",
    "solve_rig",
    "square_length_check",
    "stereo_calibrate",
    "to_calwatch_yaml",
    "to_opencv_yaml",
    "to_ros_yaml",
    "validate_rig",
]
