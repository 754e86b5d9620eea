"""A calibration version as flat columns of a LeRobot ``meta/episodes`` row.

LeRobot's metadata has no place for camera calibration; the emerging convention is per-episode
columns in ``meta/episodes/*.parquet``. Keys: ``calibration/version`` (int), then per camera
``calibration/<camera>/K`` (9 floats, row-major 3x3), ``.../dist`` (the model's coefficients,
OpenCV order), ``.../T_base_camera`` (fixed cameras) or ``.../T_ee_camera`` (wrist cameras;
``T_<parent>_camera`` for a camera on a link or on another camera; 16 floats, row-major 4x4),
``.../width``, ``.../height`` (px), ``.../model`` (``pinhole|rational|fisheye``), and
``.../time_offset_s`` (robot_time = camera_timestamp + time_offset_s). Flat lists of fixed
length map to parquet fixed-size list columns and LeRobot features of shape (9,) / (16,).
"""

from __future__ import annotations

from typing import Any

from service.storage import VersionRecord


def lerobot_columns(v: VersionRecord) -> dict[str, Any]:
    """``{"calibration/version": id, "calibration/<camera>/K": [...], ...}``."""
    out: dict[str, Any] = {"calibration/version": v.id}
    for c in v.cameras:
        m = c.intrinsics
        key = f"calibration/{c.camera_id}"
        out[f"{key}/K"] = [float(x) for x in m.K.reshape(-1)]
        out[f"{key}/dist"] = [float(x) for x in m.dist.reshape(-1)]
        out[f"{key}/T_{c.parent}_camera"] = [float(x) for x in c.T_parent_camera.reshape(-1)]
        out[f"{key}/width"] = m.width
        out[f"{key}/height"] = m.height
        out[f"{key}/model"] = m.model
        out[f"{key}/time_offset_s"] = c.time_offset_s
    return out
