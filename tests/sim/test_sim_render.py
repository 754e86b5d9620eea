"""The renderer against OpenCV's detectors: rendered corners land where the truth says."""

from __future__ import annotations

import cv2
import numpy as np
from sim_helpers import board_scene, board_views

from service.sim import Imaging, board_corners_px, ray_map, render_frame
from service.sim.rays import project_normalized
from service.sim.scenarios import TABLETOP_BOARD
from service.vision.camera import CameraModel


def test_every_ray_inverts_through_the_distortion_model(model: CameraModel) -> None:
    rays = ray_map(model, 1)
    assert rays.max_roundtrip_px < 1e-3
    valid = 1.0 if rays.valid is None else float(rays.valid.mean())
    assert valid > 0.98  # only extreme corners of a strongly distorted lens may fail


def test_charuco_corners_within_a_tenth_of_a_pixel(model: CameraModel) -> None:
    """Acceptance: 1280x720, default noise, CharucoDetector: median <= 0.1 px, p95 <= 0.3 px."""
    rng = np.random.default_rng(3)
    detector = cv2.aruco.CharucoDetector(TABLETOP_BOARD.cv_board())
    errs: list[float] = []
    for T in board_views(rng, 6, (0.4, 0.6)):
        scene = board_scene(model, T)
        img = render_frame(scene, "cam", np.eye(4), 0.0, rng)
        corners, ids, _, _ = detector.detectBoard(img)
        truth_ids, truth_px = board_corners_px(scene, "cam", np.eye(4), 0.0)
        assert ids is not None and len(ids) >= 0.8 * len(truth_ids)
        truth = dict(zip(truth_ids.tolist(), truth_px, strict=True))
        errs += [
            float(np.linalg.norm(p - truth[i]))
            for i, p in zip(ids.ravel(), corners.reshape(-1, 2), strict=True)
        ]
    e = np.array(errs)
    assert len(e) > 150
    assert np.median(e) <= 0.1, np.median(e)
    assert np.percentile(e, 95) <= 0.3, np.percentile(e, 95)


def test_same_seed_same_bytes_other_seed_differs() -> None:
    from service.sim.scenarios import wrist_model

    model = wrist_model().scaled(640, 480)
    T = board_views(np.random.default_rng(0), 1, (0.5, 0.5))[0]
    for imaging in (Imaging(), Imaging(colour=True, supersample=2)):
        scene = board_scene(model, T, imaging=imaging)
        a = render_frame(scene, "cam", np.eye(4), 0.0, np.random.default_rng(5))
        b = render_frame(scene, "cam", np.eye(4), 0.0, np.random.default_rng(5))
        c = render_frame(scene, "cam", np.eye(4), 0.0, np.random.default_rng(6))
        assert a.tobytes() == b.tobytes()
        assert a.tobytes() != c.tobytes()
        assert a.shape == ((480, 640, 3) if imaging.colour else (480, 640))


def test_numpy_projection_matches_the_camera_model(model: CameraModel) -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.6, 0.6, (500, 2))
    expected = model.project(np.column_stack([xy, np.ones(len(xy))]))
    np.testing.assert_allclose(project_normalized(model, xy), expected, atol=1e-9)


def test_any_camera_pose_renders(model: CameraModel) -> None:
    """Cameras behind, inside, edge-on to and touching the targets: an image, never an error."""
    from service.sim import Scene, SimCamera, tabletop

    small = model.scaled(160, 96)
    base = tabletop().scene
    rng = np.random.default_rng(8)
    poses = [np.eye(4)]
    for _ in range(25):
        R = cv2.Rodrigues(rng.normal(size=3) * 2.0)[0]
        t = rng.uniform([-0.2, -0.5, -0.3], [1.0, 0.5, 0.6])
        poses.append(np.vstack([np.column_stack([R, t]), [0, 0, 0, 1]]))
    poses.append(
        np.vstack([np.column_stack([np.eye(3), [0.5, 0.0, 0.0]]), [0, 0, 0, 1]])
    )  # on the board
    for T in poses:
        cam = SimCamera(camera_id="c", model=small, parent="base", T_parent_camera=T)
        scene = Scene(cameras=(cam,), board=base.board, tags=base.tags, texture_seed=1)
        img = render_frame(scene, "c", np.eye(4), 0.0, rng)
        assert img.shape == (96, 160) and img.dtype == np.uint8


def test_rays_of_a_drifted_focal_are_exact_and_a_wider_view_is_not_blanked() -> None:
    from service.sim.scenarios import wrist_model

    m = wrist_model().scaled(640, 360)
    ray_map(m)
    for scale in (1.004, 0.7):  # a thermal drift (resampled), a much wider lens (recomputed)
        K = m.K.copy()
        K[0, 0] *= scale
        K[1, 1] *= scale
        other = CameraModel(model=m.model, width=m.width, height=m.height, K=K, dist=m.dist)
        rays = ray_map(other)
        assert rays.valid is None and rays.max_roundtrip_px < 1e-3
