"""Rendered stereo pairs from the simulator, shared by the stereo tests and ``bench/bench_stereo``.

The left camera sits at the base origin; the right one is ``T_left_right`` from it (its parent
is the left camera). The board rides on the "ee" (a hand), posed in the left camera with every
corner inside both images. Each camera is one of ``calib_sim.camera_model``'s lenses at
640x360 (pinhole: the wrist lens, 70 deg; rational: the overhead lens; fisheye: the side lens,
120 deg), so a pair may mix models.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from calib_sim import HEIGHT, SPEC, WIDTH, board_poses_in_camera, camera_model
from numpy.typing import NDArray

from service.geometry import make_T, rvec_to_R
from service.sim import Imaging, Scene, SimBoard, SimCamera, render_frame
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, detect_charuco
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]

#: A 6 cm pair, slightly toed in and rolled (the issue's pair was 60.3 mm).
T_LEFT_RIGHT = make_T(rvec_to_R([0.004, -0.03, 0.002]), [0.0603, 0.0008, -0.0005])

#: The (left, right) lens-model pairs the stereo test and bench cover: same, mixed, fisheye.
MODEL_PAIRS = [
    ("pinhole", "pinhole"),
    ("rational", "rational"),
    ("pinhole", "rational"),
    ("fisheye", "fisheye"),
    ("fisheye", "pinhole"),
]


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class RenderedPairs:
    """Detections of rendered pairs and the truth they were rendered from."""

    left: CameraModel
    right: CameraModel
    T_left_right: Array
    T_left_board: list[Array]
    pairs: list[tuple[CharucoDetection, CharucoDetection]]
    spec: CharucoSpec

    def corner_error_rms_px(self) -> float:
        """sqrt(mean |detected - true|^2) over every detected corner of both cameras: the
        rendered noise, in the same 2-D sense as a calibration's rms."""
        err: list[Array] = []
        for T, (dl, dr) in zip(self.T_left_board, self.pairs, strict=True):
            for cam, det, T_cb in (
                (self.left, dl, T),
                (self.right, dr, np.linalg.inv(self.T_left_right) @ T),
            ):
                obj = self.spec.corners_board()[det.ids]
                px = cam.project(obj @ T_cb[:3, :3].T + T_cb[:3, 3])
                err.append(px - det.corners_px)
        e = np.concatenate(err)
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def _fits(cam: CameraModel, spec: CharucoSpec, T_cam_board: Array, margin_px: float) -> bool:
    w_m, h_m = spec.size_m()
    outline = np.array([[0, 0, 0], [w_m, 0, 0], [w_m, h_m, 0], [0, h_m, 0.0]])
    pts = np.vstack([spec.corners_board(), outline])
    px = cam.project(pts @ T_cam_board[:3, :3].T + T_cam_board[:3, 3])
    if not np.all(np.isfinite(px)):
        return False
    W, H = cam.width, cam.height
    return bool(
        np.all(px >= margin_px)
        and np.all(px[:, 0] <= W - 1 - margin_px)
        and np.all(px[:, 1] <= H - 1 - margin_px)
    )


def render_pairs(
    left_model: str,
    right_model: str,
    seed: int,
    *,
    n_pairs: int = 12,
    T_left_right: Array = T_LEFT_RIGHT,
    imaging: Imaging | None = None,
    spec: CharucoSpec = SPEC,
    size: tuple[int, int] = (WIDTH, HEIGHT),
) -> RenderedPairs:
    """``n_pairs`` rendered pairs (both images of each show the whole board) and detections."""
    rng = np.random.default_rng([seed, 41])
    left, right = camera_model(left_model, size), camera_model(right_model, size)
    # boards as close as the narrower lens allows while staying in both images
    f = min(left.fx, right.fx)
    k = f / 455.0 * spec.square_length_m / 0.0345
    T_rl = np.linalg.inv(T_left_right)
    poses: list[Array] = []
    while len(poses) < n_pairs:
        (T,) = board_poses_in_camera(
            left, rng, 1, spec=spec, distance_m=(0.3 * k, 0.5 * k), spread=0.5
        )
        if _fits(right, spec, T_rl @ T, 4.0):
            poses.append(T)
    scene = Scene(
        cameras=(
            SimCamera(camera_id="left", model=left, parent="base", T_parent_camera=np.eye(4)),
            SimCamera(camera_id="right", model=right, parent="left", T_parent_camera=T_left_right),
        ),
        board=SimBoard(spec=spec, parent="ee", T_parent_board=np.eye(4)),
        imaging=imaging if imaging is not None else Imaging(),
        table_z_m=None,
        texture_seed=seed,
    )
    pairs = []
    for i, T in enumerate(poses):
        dets = []
        for c, cam_id in enumerate(("left", "right")):
            img = render_frame(scene, cam_id, T, 0.0, np.random.default_rng([seed, 42, i, c]))
            dets.append(detect_charuco(img, spec))
        pairs.append((dets[0], dets[1]))
    return RenderedPairs(
        left=left,
        right=right,
        T_left_right=np.asarray(T_left_right, dtype=np.float64),
        T_left_board=poses,
        pairs=pairs,
        spec=spec,
    )
