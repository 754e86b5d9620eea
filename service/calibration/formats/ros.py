"""ROS camera_info YAML: exactly the keys ``camera_calibration_parsers`` writes.

``image_width``, ``image_height``, ``camera_name``, ``camera_matrix``, ``distortion_model``,
``distortion_coefficients``, ``rectification_matrix``, ``projection_matrix`` (each matrix as
``{rows, cols, data}``). A ROS file carries intrinsics only. The ROS GUI variant (``%YAML:1.0``
with ``!!opencv-matrix``) is read too.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from service.calibration.formats._common import (
    build,
    camera_id,
    fit_dist,
    flow,
    integer,
    matrix,
)
from service.calibration.formats._parse import parse
from service.calibration.formats.models import model_name
from service.calibration.model import CameraCalibration
from service.vision.camera import ROS_DISTORTION_MODEL


def _projection(cal: CameraCalibration) -> np.ndarray:
    """(3, 4) projection of the unrectified mono camera: [K | 0] (what ROS writes for a mono camera)."""
    P = np.zeros((3, 4))
    P[:, :3] = cal.intrinsics.K
    return P


def to_ros_yaml(cal: CameraCalibration) -> str:
    """ROS camera_info YAML, key for key what ``camera_calibration_parsers`` writes."""
    m = cal.intrinsics
    d = m.dist
    lines = [
        f"image_width: {m.width}",
        f"image_height: {m.height}",
        f"camera_name: {cal.camera_id}",
        "camera_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {flow(m.K)}",
        f"distortion_model: {ROS_DISTORTION_MODEL[m.model]}",
        "distortion_coefficients:",
        "  rows: 1",
        f"  cols: {d.size}",
        f"  data: {flow(d)}",
        "rectification_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {flow(np.eye(3))}",
        "projection_matrix:",
        "  rows: 3",
        "  cols: 4",
        f"  data: {flow(_projection(cal))}",
    ]
    return "\n".join(lines) + "\n"


def ros_from_mapping(
    raw: Mapping[str, Any],
    *,
    camera_id_: str | None,
    serial: str,
    parent: str | None,
    T_parent_camera: np.ndarray | None,
) -> CameraCalibration:
    d = {str(k).lower(): v for k, v in raw.items()}
    model = model_name(d.get("distortion_model", "plumb_bob"), "ROS camera_info")
    dist = matrix(d, "distortion_coefficients").reshape(-1)
    return build(
        camera_id=camera_id(d.get("camera_name"), camera_id_),
        serial=serial,
        model=model,
        width=integer(d, "image_width"),
        height=integer(d, "image_height"),
        K=matrix(d, "camera_matrix", (3, 3)),
        dist=fit_dist(model, dist, "ROS camera_info"),
        parent=parent,
        T_parent_camera=T_parent_camera,
        rms_px=None,
        time_offset_s=0.0,
    )


def from_ros_yaml(
    text: str,
    *,
    camera_id: str | None = None,
    serial: str = "",
    parent: str | None = None,
    T_parent_camera: np.ndarray | None = None,
) -> CameraCalibration:
    """Read a ROS camera_info YAML (plain, or the GUI's ``%YAML:1.0`` variant).

    ``camera_id`` defaults to the file's ``camera_name``. Without ``T_parent_camera`` the
    camera is intrinsics-only (a ROS file has no extrinsics).
    """
    _, raw = parse(text)
    return ros_from_mapping(
        raw, camera_id_=camera_id, serial=serial, parent=parent, T_parent_camera=T_parent_camera
    )
