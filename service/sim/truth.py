"""Ground truth for rendered frames: target poses in a camera and their projected corners.

Pixel coordinates follow OpenCV's pixel-centre convention, the same as the renderer, so a
perfect detector returns exactly these. A corner counts as visible when it lies in front of the
camera, on a target whose printed face looks at the camera, inside the image by ``margin_px``
and where the camera's rays are valid. Occlusion between targets is not checked.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import invert
from service.sim.rays import ray_map
from service.sim.scene import Scene
from service.vision.camera import CameraModel
from service.vision.targets import tag_corners_tag

Array = NDArray[np.float64]


def T_camera_board(scene: Scene, camera_id: str, T_base_ee: ArrayLike, t_s: float) -> Array:
    """(4, 4) the board's true pose in the camera frame."""
    return invert(scene.T_base_camera(camera_id, T_base_ee, t_s)) @ scene.T_base_board(T_base_ee)


def T_camera_tag(
    scene: Scene, camera_id: str, tag_id: int, T_base_ee: ArrayLike, t_s: float
) -> Array:
    """(4, 4) a tag's true pose in the camera frame."""
    T_base_cam = scene.T_base_camera(camera_id, T_base_ee, t_s)
    return invert(T_base_cam) @ scene.T_base_tag(tag_id, T_base_ee, t_s)


def _visible(model: CameraModel, p_cam: Array, px: Array, margin_px: float) -> NDArray[np.bool_]:
    ok = (p_cam[:, 2] > 1e-6) & np.all(np.isfinite(px), axis=1)
    ok &= (px[:, 0] >= margin_px) & (px[:, 0] <= model.width - 1 - margin_px)
    ok &= (px[:, 1] >= margin_px) & (px[:, 1] <= model.height - 1 - margin_px)
    rays = ray_map(model, 1)
    if rays.valid is not None and np.any(ok):
        iu = np.clip(np.rint(px[ok, 0]).astype(int), 0, model.width - 1)
        iv = np.clip(np.rint(px[ok, 1]).astype(int), 0, model.height - 1)
        ok[np.flatnonzero(ok)] = rays.valid[iv, iu]
    return np.asarray(ok, dtype=np.bool_)


def board_corners_px(
    scene: Scene, camera_id: str, T_base_ee: ArrayLike, t_s: float, margin_px: float = 0.0
) -> tuple[NDArray[np.int64], Array]:
    """The visible ChArUco corners: ids (N,) int64 and pixels (N, 2) float64."""
    if scene.board is None:
        raise ValueError("this scene has no board")
    T_cb = T_camera_board(scene, camera_id, T_base_ee, t_s)
    model = scene.camera_model(camera_id, t_s)
    if invert(T_cb)[2, 3] >= 0:  # camera behind the board (board z points into the print)
        return np.zeros(0, np.int64), np.zeros((0, 2))
    q = scene.board.spec.corners_board()
    p = q @ T_cb[:3, :3].T + T_cb[:3, 3]
    px = model.project(p)
    ok = _visible(model, p, px, margin_px)
    return np.flatnonzero(ok).astype(np.int64), px[ok]


def tag_corners_px(
    scene: Scene, camera_id: str, T_base_ee: ArrayLike, t_s: float, margin_px: float = 0.0
) -> dict[int, Array]:
    """Tags whose four outer black-border corners are all visible: id -> (4, 2) pixels, in
    API.md's order (top-left, top-right, bottom-right, bottom-left as printed)."""
    model = scene.camera_model(camera_id, t_s)
    out: dict[int, Array] = {}
    for tag in scene.tags:
        T_ct = T_camera_tag(scene, camera_id, tag.tag_id, T_base_ee, t_s)
        if invert(T_ct)[2, 3] <= 0:  # camera behind the tag (tag z points out of the print)
            continue
        p = tag_corners_tag(tag.size_m) @ T_ct[:3, :3].T + T_ct[:3, 3]
        px = model.project(p)
        if np.all(_visible(model, p, px, margin_px)):
            out[tag.tag_id] = px
    return out
