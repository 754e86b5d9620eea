"""Cameras and scenes shared by the simulator tests: one camera of each model at 1280x720."""

from __future__ import annotations

import numpy as np

from service.geometry import make_T, rvec_to_R
from service.sim import Scene, SimBoard, SimCamera, SimTag, look_at
from service.sim.scenarios import TABLETOP_BOARD, overhead_model, side_model, wrist_model
from service.vision.camera import CameraModel

MODELS = {"pinhole": wrist_model, "rational": overhead_model, "fisheye": side_model}
#: The board lies face up on the table, its top-left corner at BOARD_ORIGIN.
BOARD_ORIGIN = np.array([0.36, 0.10, 0.0])
T_BASE_BOARD = make_T(rvec_to_R([np.pi, 0.0, 0.0]), BOARD_ORIGIN)
BOARD_CENTRE = BOARD_ORIGIN + np.array([4 * 0.0345, -3 * 0.0345, 0.0])


def board_scene(model: CameraModel, T_base_cam: np.ndarray, **kw: object) -> Scene:
    """A single fixed camera at ``T_base_cam`` and the board on the table."""
    cam = SimCamera(camera_id="cam", model=model, parent="base", T_parent_camera=T_base_cam)
    board = SimBoard(spec=TABLETOP_BOARD, parent="base", T_parent_board=T_BASE_BOARD)
    return Scene(cameras=(cam,), board=board, **kw)  # type: ignore[arg-type]


def board_views(
    rng: np.random.Generator, n: int, distance_m: tuple[float, float]
) -> list[np.ndarray]:
    """``n`` camera poses looking at the board centre, tilted up to ~30 degrees, rolled +-30."""
    out = []
    for _ in range(n):
        d = rng.uniform(*distance_m)
        off = rng.uniform(-0.3, 0.3, 2) * d
        eye = BOARD_CENTRE + np.array([off[0], off[1], d])
        T = look_at(eye, BOARD_CENTRE + np.append(rng.uniform(-0.02, 0.02, 2), 0.0), up=(1, 0, 0))
        out.append(T @ make_T(rvec_to_R([0, 0, rng.uniform(-0.5, 0.5)]), np.zeros(3)))
    return out


def tag_scene(model: CameraModel, T_base_cam: np.ndarray, size_m: float = 0.06) -> Scene:
    cam = SimCamera(camera_id="cam", model=model, parent="base", T_parent_camera=T_base_cam)
    tag = SimTag(tag_id=7, size_m=size_m, parent="base", T_parent_tag=np.eye(4))
    return Scene(cameras=(cam,), tags=(tag,))
