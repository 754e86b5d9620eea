"""Rendered ChArUco views of the example rig's board through a known 640x480 pinhole lens."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from service.config import Settings
from service.geometry import make_T, rvec_to_R
from service.sim import Scene, SimBoard, SimCamera, render_frame
from service.vision.camera import CameraModel
from service.vision.targets import CharucoSpec

WIDTH, HEIGHT = 640, 480
TRUE_CAMERA = CameraModel(
    model="pinhole",
    width=WIDTH,
    height=HEIGHT,
    K=np.array([[520.0, 0.0, 322.5], [0.0, 518.0, 241.0], [0.0, 0.0, 1.0]]),
    dist=np.array([-0.12, 0.05, 0.0005, -0.0003, 0.0]),
)


def with_640x480_wrist(s: Settings) -> Settings:
    """The example settings with the wrist camera streaming 640x480."""
    rig = s.rigs[0]
    cams = [
        c.model_copy(update={"width": WIDTH, "height": HEIGHT}) if c.id == "wrist" else c
        for c in rig.cameras
    ]
    return s.model_copy(update={"rigs": [rig.model_copy(update={"cameras": cams})]})


def board_poses(spec: CharucoSpec, n: int, seed: int) -> list[NDArray[np.float64]]:
    """``n`` poses T_camera_board, 0.35-0.6 m away, tilted up to 40 deg, whole board in view."""
    rng = np.random.default_rng(seed)
    obj = spec.corners_board()
    w_m, h_m = spec.size_m()
    outline = np.array([[0, 0, 0], [w_m, 0, 0], [w_m, h_m, 0], [0, h_m, 0.0]])
    pts = np.vstack([obj, outline])
    centre_b = obj.mean(axis=0)
    out: list[NDArray[np.float64]] = []
    while len(out) < n:
        u = WIDTH / 2 + rng.uniform(-0.7, 0.7) * WIDTH / 2
        v = HEIGHT / 2 + rng.uniform(-0.7, 0.7) * HEIGHT / 2
        ray = np.append(TRUE_CAMERA.normalize(np.array([[u, v]]))[0], 1.0)
        centre_c = ray / np.linalg.norm(ray) * rng.uniform(0.35, 0.6)
        a = rng.uniform(0, 2 * np.pi)
        tilt = np.radians(rng.uniform(10, 40))
        R = rvec_to_R(tilt * np.array([np.cos(a), np.sin(a), 0.0])) @ rvec_to_R(
            [0.0, 0.0, np.radians(rng.uniform(-30, 30))]
        )
        T = make_T(R, centre_c - R @ centre_b)
        px = TRUE_CAMERA.project(pts @ R.T + T[:3, 3])
        inside = (px[:, 0] > 6) & (px[:, 0] < WIDTH - 7) & (px[:, 1] > 6) & (px[:, 1] < HEIGHT - 7)
        if np.all(np.isfinite(px)) and np.all(inside):
            out.append(T)
    return out


def render_views(spec: CharucoSpec, n: int = 8, seed: int = 3) -> list[bytes]:
    """``n`` PNG-encoded renders of the board (8-bit gray, sensor noise and blur)."""
    out = []
    for i, T in enumerate(board_poses(spec, n, seed)):
        scene = Scene(
            cameras=(
                SimCamera(
                    camera_id="cam", model=TRUE_CAMERA, parent="base", T_parent_camera=np.eye(4)
                ),
            ),
            board=SimBoard(spec=spec, parent="base", T_parent_board=T),
            table_z_m=None,
            texture_seed=seed,
        )
        img = render_frame(scene, "cam", np.eye(4), 0.0, np.random.default_rng([seed, i]))
        ok, buf = cv2.imencode(".png", img)
        assert ok
        out.append(buf.tobytes())
    return out
