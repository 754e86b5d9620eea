"""Pose helpers shared by the monitors: robust averaging, multi-tag camera poses."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import average_rotations, invert, make_T, transform_points
from service.vision.apriltag import TagDetection
from service.vision.camera import CameraModel
from service.vision.targets import tag_corners_tag

Array = NDArray[np.float64]


def average_pose(Ts: ArrayLike) -> Array:
    """Robust mean of (N, 4, 4) poses: per-axis median translation, chordal mean rotation."""
    T = np.asarray(Ts, dtype=np.float64).reshape(-1, 4, 4)
    return make_T(average_rotations(T[:, :3, :3]), np.median(T[:, :3, 3], axis=0))


def camera_pose_from_tags(
    detections: Sequence[TagDetection],
    T_base_tags: Mapping[int, Array],
    camera: CameraModel,
) -> Array | None:
    """``T_base_cam`` (4, 4) from every detected tag with a known base pose, or None.

    One tag: ``T_base_tag @ inv(T_cam_tag)``, as API.md defines it. Several: one PnP over all
    their corners (undistorted through the camera model), started from the first tag's pose;
    it uses the tags' spread, which a single tag's orientation error would otherwise amplify
    into the camera position.
    """
    known = [d for d in detections if d.tag_id in T_base_tags]
    if not known:
        return None
    first = known[0]
    T_base_cam0 = T_base_tags[first.tag_id] @ invert(first.T_cam_tag)
    if len(known) == 1:
        return T_base_cam0
    obj = np.concatenate(
        [transform_points(T_base_tags[d.tag_id], tag_corners_tag(d.size_m)) for d in known]
    )  # (4K, 3) base frame
    img = np.concatenate([d.corners_px for d in known])  # (4K, 2)
    norm = camera.normalize(img)
    if not np.all(np.isfinite(norm)):
        return T_base_cam0
    T_cam_base0 = invert(T_base_cam0)
    rvec0 = cv2.Rodrigues(T_cam_base0[:3, :3])[0]  # (3, 1); cv2 is ~10x faster than scipy here
    ok, rvec, tvec = cv2.solvePnP(
        obj,
        norm.reshape(-1, 1, 2),
        np.eye(3),
        None,
        rvec=rvec0.copy(),
        tvec=T_cam_base0[:3, 3].reshape(3, 1).copy(),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        return T_base_cam0
    T_cam_base = make_T(
        cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0], np.asarray(tvec).reshape(3)
    )
    return invert(T_cam_base)
