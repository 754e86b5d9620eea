"""Rigid-body geometry: the conventions every other module relies on.

Conventions (written once, here and in the README):

- Units: metres, radians and seconds. Millimetres, degrees and milliseconds appear only in
  names that say so (``*_mm``, ``*_deg``, ``*_ms``).
- ``T_a_b`` is the pose of frame ``b`` expressed in frame ``a``: a ``(4, 4) float64`` homogeneous
  matrix mapping points from ``b`` to ``a`` (``p_a = T_a_b @ p_b``). Chains read left to right:
  ``T_base_cam = T_base_ee @ T_ee_cam``.
- Quaternions are ``(x, y, z, w)`` (ROS order). Rotation vectors are axis * angle (OpenCV's rvec).
- Camera frames are OpenCV's: x right, y down, z forward.
"""

from service.geometry.interpolate import interpolate_poses
from service.geometry.rotations import (
    R_to_quat_xyzw,
    R_to_rvec,
    average_rotations,
    quat_xyzw_to_R,
    rotation_angle_rad,
    rvec_to_R,
)
from service.geometry.se3 import (
    GeometryError,
    T_from_quat_xyzw,
    T_from_rvec_tvec,
    compose,
    invert,
    make_T,
    quat_xyzw_from_T,
    rvec_tvec_from_T,
    transform_points,
    translation_distance_m,
    validate_T,
)

__all__ = [
    "GeometryError",
    "R_to_quat_xyzw",
    "R_to_rvec",
    "T_from_quat_xyzw",
    "T_from_rvec_tvec",
    "average_rotations",
    "compose",
    "interpolate_poses",
    "invert",
    "make_T",
    "quat_xyzw_from_T",
    "quat_xyzw_to_R",
    "rotation_angle_rad",
    "rvec_to_R",
    "rvec_tvec_from_T",
    "transform_points",
    "translation_distance_m",
    "validate_T",
]
