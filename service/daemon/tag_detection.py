"""What a detection thread runs on one decoded frame: the fixed tags and the ee tag, placed.

:func:`detect_frame_tags` is the whole of it (the pipeline calls it, and so do the NASA-photo
test and ``bench detection``, so their figures are the daemon's): each tag's expected corners
from where it should be (this camera's reference, else the rig-wide one, else
``fixed_tags.nominal``; FK for the ee tag and a wrist camera), projected through the pinned
calibration, and the detector settings that :func:`detection_settings` builds from the
camera's ``detection`` config, which choose per tag from that expected size.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from service.calibration.model import PARENT_BASE, PARENT_EE, CameraCalibration, TagReference
from service.config import RigConfig
from service.vision.apriltag import (
    DetectionSettings,
    DetectorConfig,
    TagDetection,
    detect_tags,
    expected_corners_px,
)

Gray = NDArray[np.uint8]


def detection_settings(rig: RigConfig, camera_id: str) -> DetectionSettings:
    """The detector settings of one camera, from ``detection`` (the rig's, then the camera's)."""
    d = rig.detection_for(camera_id)
    family = rig.fixed_tags.family if rig.fixed_tags is not None else None
    if family is None and rig.ee_tag is not None:
        family = rig.ee_tag.family
    return DetectionSettings(
        base=DetectorConfig(family=family or "tag36h11"),
        decimate=None if d.decimate == "auto" else float(d.decimate),
        refine_edges=None if d.refine_edges == "auto" else bool(d.refine_edges),
        min_tag_px=d.min_tag_px,
    )


def detect_frame_tags(
    gray: Gray,
    rig: RigConfig,
    cal: CameraCalibration,
    refs: list[TagReference],
    T_base_ee: NDArray[np.float64] | None,
    settings: DetectionSettings | DetectorConfig,
) -> list[TagDetection]:
    """The rig's tags in one frame of camera ``cal`` (its image may be a rescaled stream).

    ``refs``: the pinned version's tag references; ``T_base_ee`` (4, 4): the robot state
    nearest the frame, if one is close enough.
    """
    model = cal.intrinsics
    h, w = gray.shape
    if (w, h) != (model.width, model.height):
        model = model.scaled(w, h)
    sizes: dict[int, float] = {}
    places: dict[int, NDArray[np.float64]] = {}
    if rig.fixed_tags is not None:
        sizes.update(dict.fromkeys(rig.fixed_tags.ids, rig.fixed_tags.size))
        places = fixed_tag_places(rig, cal, refs)
    if rig.ee_tag is not None:
        sizes[rig.ee_tag.id] = rig.ee_tag.size
    T_base_cam: NDArray[np.float64] | None = None
    if cal.parent == PARENT_BASE:
        T_base_cam = cal.T_parent_camera
    elif cal.parent == PARENT_EE and T_base_ee is not None:
        T_base_cam = T_base_ee @ cal.T_parent_camera
    expected: dict[int, NDArray[np.float64]] = {}
    if T_base_cam is not None:
        T_cam_base = np.linalg.inv(T_base_cam)
        for tag_id, T_base_tag in places.items():
            expected[tag_id] = expected_corners_px(model, T_cam_base @ T_base_tag, sizes[tag_id])
        if rig.ee_tag is not None and T_base_ee is not None and cal.parent == PARENT_BASE:
            T_base_tag = T_base_ee @ rig.ee_tag.T_ee_tag.T()
            expected[rig.ee_tag.id] = expected_corners_px(
                model, T_cam_base @ T_base_tag, rig.ee_tag.size
            )
    expected = {k: v for k, v in expected.items() if np.all(np.isfinite(v))}
    return detect_tags(gray, model, size_m=sizes, cfg=settings, expected_px=expected or None)


def fixed_tag_places(
    rig: RigConfig, cal: CameraCalibration, refs: list[TagReference]
) -> dict[int, NDArray[np.float64]]:
    """Where each fixed tag should be (T_base_tag): this camera's reference, else the rig-wide
    one, else the configured nominal place."""
    assert rig.fixed_tags is not None
    out: dict[int, NDArray[np.float64]] = {}
    for tag_id, pose in rig.fixed_tags.nominal.items():
        out[tag_id] = pose.T()
    for r in refs:
        if r.camera_id is None and r.tag_id in rig.fixed_tags.ids:
            out[r.tag_id] = r.T_base_tag
    for r in refs:
        if r.camera_id == cal.camera_id and r.tag_id in rig.fixed_tags.ids:
            out[r.tag_id] = r.T_base_tag
    return out
