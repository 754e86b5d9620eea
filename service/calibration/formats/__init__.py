"""Camera calibration files: calwatch, ROS camera_info, OpenCV FileStorage, Kalibr, mrcal.

All functions work on strings; the caller reads and writes the files. Reading recognises the
format from the content (:func:`load_camera_file`, :func:`load_camera_files`); writing takes
the format's name (:func:`dump_camera`, :func:`dump_cameras`). A camera that a format cannot hold
without losing something (a rational model in Kalibr, a fisheye in mrcal, a skew) is an
:class:`UnsupportedByFormat` error naming the formats that can hold it.

- ``calwatch``: API.md's camera object as YAML or JSON (pose optional: intrinsics-only files
  are valid); a whole version as the API returns it and ``?format=lerobot``'s columns are read
  too (:mod:`.calwatch`).
- ``ros``: camera_info YAML, key for key what ``camera_calibration_parsers`` writes (:mod:`.ros`).
- ``opencv``: FileStorage YAML or XML of any OpenCV version, read with ``cv2.FileStorage``
  (:mod:`.opencv`).
- ``kalibr``: camchain YAML, ``T_cn_cnm1`` chains becoming camera parents (:mod:`.kalibr`).
- ``mrcal``: ``.cameramodel``, LENSMODEL_OPENCV4/5/8 (:mod:`.mrcal`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

from service.calibration.formats._common import (
    FORMATS,
    HOLDERS,
    FileFormat,
    InvalidCalibrationFile,
    UnsupportedByFormat,
)
from service.calibration.formats._parse import parse
from service.calibration.formats.calwatch import (
    LEROBOT_PREFIX,
    calwatch_from_mapping,
    from_calwatch_yaml,
    lerobot_from_mapping,
    to_calwatch_yaml,
    version_from_mapping,
)
from service.calibration.formats.kalibr import is_camchain, kalibr_from_mapping, to_kalibr_yaml
from service.calibration.formats.mrcal import (
    is_cameramodel,
    mrcal_from_mapping,
    to_mrcal_cameramodel,
)
from service.calibration.formats.opencv import (
    from_opencv_yaml,
    opencv_from_mapping,
    to_opencv_yaml,
)
from service.calibration.formats.ros import from_ros_yaml, ros_from_mapping, to_ros_yaml
from service.calibration.model import CameraCalibration

#: What :func:`detect_format` may answer: a format, or a calwatch version / LeRobot columns.
Detected = str

__all__ = [
    "FORMATS",
    "HOLDERS",
    "FileFormat",
    "InvalidCalibrationFile",
    "UnsupportedByFormat",
    "detect_format",
    "dump_camera",
    "dump_cameras",
    "from_calwatch_yaml",
    "from_opencv_yaml",
    "from_ros_yaml",
    "load_camera_file",
    "load_camera_files",
    "to_calwatch_yaml",
    "to_kalibr_yaml",
    "to_mrcal_cameramodel",
    "to_opencv_yaml",
    "to_ros_yaml",
]


def _detect(kind: str, raw: Mapping[str, Any]) -> str:
    keys = {str(k).lower() for k in raw}
    if kind == "python" or is_cameramodel(raw):
        if not is_cameramodel(raw):
            raise InvalidCalibrationFile(
                "an mrcal .cameramodel needs lensmodel, intrinsics, extrinsics and imagersize"
            )
        return "mrcal"
    if "cameras" in keys and isinstance(raw.get("cameras"), list):
        return "version"
    if any(str(k).startswith(LEROBOT_PREFIX) for k in raw):
        return "lerobot"
    if is_camchain(raw):
        return "kalibr"
    if {"k", "dist"} <= keys and ("camera_id" in keys or "model" in keys):
        return "calwatch"
    if "projection_matrix" in keys or "rectification_matrix" in keys:
        return "ros"
    if kind == "filestorage" or any(
        k.replace("_", "") in ("cameramatrix", "intrinsicmatrix") for k in keys
    ):
        return "opencv"
    raise InvalidCalibrationFile(
        "not a camera calibration file: expected calwatch keys (camera_id, model, K, dist), ROS "
        "camera_info keys (camera_matrix, projection_matrix), OpenCV keys (camera_matrix, "
        "distortion_coefficients), a Kalibr camchain (cam0: {camera_model, intrinsics, ...}) or "
        "an mrcal .cameramodel (lensmodel, intrinsics, imagersize)"
    )


def detect_format(text: str) -> Detected:
    """Which format ``text`` is, from its content: a :data:`FORMATS` name, or ``version`` /
    ``lerobot`` for what the API returns for a whole version."""
    kind, raw = parse(text)
    return _detect(kind, raw)


def load_camera_files(
    text: str, *, serial: str | None = None, parent: str | None = None
) -> list[CameraCalibration]:
    """Every camera of ``text`` in any format (a camchain or a version holds several).

    ``parent``: the frame of a pose whose file does not name it (an mrcal file from mrcal
    itself); files that carry no pose give intrinsics-only cameras.
    """
    kind, raw = parse(text)
    fmt = _detect(kind, raw)
    if fmt == "version":
        cams = version_from_mapping(raw)
    elif fmt == "lerobot":
        cams = lerobot_from_mapping(raw)
    elif fmt == "kalibr":
        cams = kalibr_from_mapping(raw)
    elif fmt == "mrcal":
        cams = [mrcal_from_mapping(raw, camera_id_=None, parent=parent)]
    elif fmt == "calwatch":
        cams = [calwatch_from_mapping(raw, None)]
    elif fmt == "ros":
        cams = [
            ros_from_mapping(
                raw, camera_id_=None, serial=serial or "", parent=None, T_parent_camera=None
            )
        ]
    else:
        cams = [
            opencv_from_mapping(
                raw, camera_id_=None, serial=serial, model=None, parent=None, T_parent_camera=None
            )
        ]
    if serial is not None:
        cams = [dataclasses.replace(c, serial=serial) for c in cams]
    return cams


def load_camera_file(
    text: str,
    *,
    camera_id: str | None = None,
    serial: str | None = None,
    parent: str | None = None,
) -> CameraCalibration:
    """The one camera of ``text``, in any format, recognised from its content.

    ``camera_id`` names a one-camera file's camera (instead of the name in the file); in a file
    of several cameras (a camchain, a version) it picks the camera by its id or by ``camN``.
    """
    kind, raw = parse(text)
    fmt = _detect(kind, raw)
    if fmt in ("version", "lerobot", "kalibr"):
        cams = load_camera_files(text, serial=serial)
        if len(cams) == 1 and camera_id is None:
            return cams[0]
        ids = [c.camera_id for c in cams]
        if camera_id is None:
            raise InvalidCalibrationFile(
                f"the file holds {len(cams)} cameras ({', '.join(ids)}); choose one by its id"
            )
        for n, c in enumerate(cams):
            if camera_id in (c.camera_id, f"cam{n}"):
                return c
        if len(cams) == 1:
            return dataclasses.replace(cams[0], camera_id=camera_id)
        raise InvalidCalibrationFile(
            f"the file has no camera {camera_id!r}; it holds {', '.join(ids)}"
        )
    if fmt == "mrcal":
        cal = mrcal_from_mapping(raw, camera_id_=camera_id, parent=parent)
    elif fmt == "calwatch":
        cal = calwatch_from_mapping(raw, camera_id)
    elif fmt == "ros":
        return ros_from_mapping(
            raw, camera_id_=camera_id, serial=serial or "", parent=None, T_parent_camera=None
        )
    else:
        cal = opencv_from_mapping(
            raw, camera_id_=camera_id, serial=serial, model=None, parent=None, T_parent_camera=None
        )
    return cal if serial is None else dataclasses.replace(cal, serial=serial)


def dump_camera(cal: CameraCalibration, fmt: FileFormat) -> str:
    """``cal`` in one format (``kalibr``: a camchain of this one camera)."""
    if fmt == "ros":
        return to_ros_yaml(cal)
    if fmt == "opencv":
        return to_opencv_yaml(cal)
    if fmt == "calwatch":
        return to_calwatch_yaml(cal)
    if fmt == "kalibr":
        return to_kalibr_yaml([cal])
    if fmt == "mrcal":
        return to_mrcal_cameramodel(cal)
    raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")


def dump_cameras(cals: Sequence[CameraCalibration], fmt: FileFormat) -> str:
    """Several cameras in one file: only a Kalibr camchain holds more than one camera."""
    if fmt == "kalibr":
        return to_kalibr_yaml(cals)
    if len(cals) != 1:
        raise UnsupportedByFormat(
            f"a {fmt} file holds one camera, not {len(cals)}; choose one camera, or use kalibr"
        )
    return dump_camera(cals[0], fmt)
