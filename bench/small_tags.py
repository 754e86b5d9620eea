"""Rendered frames of one small tag each (bench detection and tests/vision/test_small_tags.py).

One tag36h11 tag per 480x360 pinhole frame (fx 800 px, service.sim's default imaging: blur,
read and shot noise, vignetting), tilted up to 0.9 rad about a random axis, its face-on side in
pixels set by its distance, with the corners where it should appear (from its true pose: a
fixed camera's reference) for the predicted-region search.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from service.geometry import make_T, rvec_to_R
from service.sim import Scene, SimCamera, SimTag, T_camera_tag, render_frame, tag_corners_px
from service.vision.apriltag import expected_corners_px
from service.vision.camera import CameraModel

W, H, FX = 480, 360, 800.0
SIZE_M = 0.06
TAG_ID = 3
#: image (H, W) uint8, true corners (4, 2), expected corners (4, 2)
Frame = tuple[NDArray[np.uint8], NDArray[np.float64], NDArray[np.float64]]


def camera() -> CameraModel:
    K = np.array([[FX, 0, (W - 1) / 2], [0, FX, (H - 1) / 2], [0, 0, 1.0]])
    return CameraModel(model="pinhole", width=W, height=H, K=K, dist=np.array([0.003, 0, 0, 0, 0]))


def frames(side_px: float, n: int) -> list[Frame]:
    """``n`` frames of a 60 mm tag whose face-on side is ``side_px``, seeded by size and index."""
    cam = camera()
    out = []
    for s in range(n):
        rng = np.random.default_rng(int(1000 * side_px) + s)
        z = FX * SIZE_M / side_px
        tilt, az = rng.uniform(0, 0.9), rng.uniform(0, 2 * np.pi)
        R = rvec_to_R([np.pi, 0, 0]) @ rvec_to_R(
            [tilt * np.cos(az), tilt * np.sin(az), rng.uniform(-np.pi, np.pi)]
        )
        T = make_T(R, [rng.uniform(-0.1, 0.1) * z, rng.uniform(-0.1, 0.1) * z, z])
        sc = Scene(
            cameras=(
                SimCamera(camera_id="c", model=cam, parent="base", T_parent_camera=np.eye(4)),
            ),
            tags=(SimTag(tag_id=TAG_ID, size_m=SIZE_M, parent="base", T_parent_tag=T),),
            table_z_m=None,
            texture_seed=s,
        )
        img = render_frame(sc, "c", np.eye(4), 0.0, rng)
        truth = tag_corners_px(sc, "c", np.eye(4), 0.0)[TAG_ID]
        T_cam_tag = T_camera_tag(sc, "c", TAG_ID, np.eye(4), 0.0)
        out.append((img, truth, expected_corners_px(cam, T_cam_tag, SIZE_M)))
    return out
