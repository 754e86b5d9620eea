"""Targets, camera models, detection and PnP: pure image geometry over numpy arrays."""

from service.vision.camera import DIST_LENGTH, ROS_DISTORTION_MODEL, CameraModel, ModelName
from service.vision.targets import (
    APRILTAG_FAMILIES,
    CharucoSpec,
    TagSpec,
    aruco_dictionary,
    tag_corners_tag,
)

__all__ = [
    "APRILTAG_FAMILIES",
    "DIST_LENGTH",
    "ROS_DISTORTION_MODEL",
    "CameraModel",
    "CharucoSpec",
    "ModelName",
    "TagSpec",
    "aruco_dictionary",
    "tag_corners_tag",
]
