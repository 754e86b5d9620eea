"""Scenes over time: perturbations move what the renderer draws, trajectories, scenarios."""

from __future__ import annotations

import cv2
import numpy as np
from sim_helpers import T_BASE_BOARD, board_scene, board_views

from service.geometry import make_T, rotation_angle_rad
from service.sim import (
    ClockOffset,
    FocalDrift,
    Imaging,
    Scene,
    SimBoard,
    SimCamera,
    SimTag,
    TagKnock,
    board_corners_px,
    bump_camera,
    recalibration_poses,
    render_frame,
    render_radiance,
    scenario,
    slip_mount,
    tabletop,
    tag_corners_px,
)
from service.sim.scenarios import T_EE_WRIST, TABLETOP_BOARD, wrist_model
from service.vision.apriltag import DetectorConfig, detect_corners

EYE = np.eye(4)


def test_a_bumped_fixed_camera_sees_the_tags_where_the_bumped_truth_says() -> None:
    sc = scenario("tabletop", seed=1, duration_s=20.0)
    bump = bump_camera("overhead", 5.0, [0.003, -0.002, 0.001], [0.0, 0.004, -0.003])
    scene = sc.scene.with_perturbations(bump)
    T = sc.trajectory.pose(0.0)
    before = tag_corners_px(scene, "overhead", T, 4.0)
    after = tag_corners_px(scene, "overhead", T, 6.0)
    assert set(before) >= {0, 1, 2, 3}
    moved = np.median([np.linalg.norm(after[i] - before[i], axis=1).mean() for i in (0, 1, 2, 3)])
    assert moved > 2.0  # a 0.3 degree bump moves the image by several pixels
    img = render_frame(scene, "overhead", T, 6.0, np.random.default_rng(0))
    found = {t.tag_id: t.corners_px for t in detect_corners(img, DetectorConfig())}
    for i in (0, 1, 2, 3):
        assert np.abs(found[i] - after[i]).max() < 0.5
    np.testing.assert_allclose(
        scene.T_parent_camera("overhead", 6.0),
        sc.scene.camera("overhead").T_parent_camera @ bump.delta(6.0),
    )


def test_slip_ramps_linearly_and_clock_offset_shifts_stamps() -> None:
    slip = slip_mount("wrist", 10.0, 20.0, [0.0, 0.0, 0.004], [0.0, 0.0, 0.02])
    assert slip.progress(5.0) == 0.0 and slip.progress(20.0) == 0.5 and slip.progress(40.0) == 1.0
    np.testing.assert_allclose(slip.delta(20.0)[:3, 3], [0.0, 0.0, 0.002])
    sc = scenario("tabletop", duration_s=5.0)
    scene = sc.scene.with_perturbations(
        slip, ClockOffset(camera_id="wrist", start_s=3.0, offset_s=0.012)
    )
    assert scene.camera_timestamp("wrist", 2.0) == 2.0
    assert abs(scene.camera_timestamp("wrist", 4.0) - (4.0 - 0.012)) < 1e-12
    assert scene.camera_timestamp("overhead", 4.0) == 4.0
    T = sc.trajectory.pose(0.0)
    d = np.linalg.inv(scene.T_base_camera("wrist", T, 0.0)) @ scene.T_base_camera("wrist", T, 30.0)
    assert abs(np.linalg.norm(d[:3, 3]) - 0.004) < 1e-9
    assert abs(rotation_angle_rad(d[:3, :3], np.eye(3)) - 0.02) < 1e-9


def test_focal_drift_renders_through_the_drifted_intrinsics() -> None:
    model = wrist_model().scaled(640, 360)
    T = board_views(np.random.default_rng(4), 1, (0.5, 0.5))[0]
    scene = board_scene(model, T).with_perturbations(
        FocalDrift(camera_id="cam", start_s=0.0, duration_s=10.0, relative_change=0.02)
    )
    assert abs(scene.camera_model("cam", 5.0).fx / model.fx - 1.01) < 1e-12
    img = render_frame(scene, "cam", EYE, 5.0, np.random.default_rng(0))
    corners, ids, _, _ = cv2.aruco.CharucoDetector(TABLETOP_BOARD.cv_board()).detectBoard(img)
    tid, tpx = board_corners_px(scene, "cam", EYE, 5.0)
    truth = dict(zip(tid.tolist(), tpx, strict=True))
    err = [
        np.linalg.norm(p - truth[i])
        for i, p in zip(ids.ravel(), corners.reshape(-1, 2), strict=True)
    ]
    assert len(err) >= 25 and np.median(err) < 0.1
    _, undrifted = board_corners_px(board_scene(model, T), "cam", EYE, 5.0)
    assert np.abs(undrifted - tpx).max() > 1.0  # the drift is visible, and the truth follows it


def test_a_knocked_tag_moves_and_the_nearest_plane_wins() -> None:
    model = wrist_model().scaled(640, 360)
    T_base_cam = make_T(np.diag([1.0, -1.0, -1.0]), [0.5, 0.0, 0.5])  # looking straight down
    above = SimTag(
        tag_id=5, size_m=0.05, parent="base", T_parent_tag=make_T(np.eye(3), [0.5, 0.0, 0.05])
    )
    below = SimTag(
        tag_id=6, size_m=0.05, parent="base", T_parent_tag=make_T(np.eye(3), [0.56, 0.0, -0.05])
    )
    scene = board_scene(model, T_base_cam, imaging=Imaging(blur_sigma_px=0.0))
    with_tags = Scene(
        cameras=scene.cameras, board=scene.board, tags=(above, below), imaging=scene.imaging
    )
    a = render_radiance(with_tags, "cam", EYE, 0.0)
    b = render_radiance(scene, "cam", EYE, 0.0)
    px_above = tag_corners_px(with_tags, "cam", EYE, 0.0)[5].mean(axis=0).round().astype(int)
    px_below = tag_corners_px(with_tags, "cam", EYE, 0.0)[6].mean(axis=0).round().astype(int)
    # the tag above the board hides it; the one under the board is hidden by it
    win = (slice(px_above[1] - 3, px_above[1] + 4), slice(px_above[0] - 3, px_above[0] + 4))
    assert np.any(a[win] != b[win])
    win = (slice(px_below[1] - 3, px_below[1] + 4), slice(px_below[0] - 3, px_below[0] + 4))
    assert np.array_equal(a[win], b[win])
    knocked = with_tags.with_perturbations(
        TagKnock(tag_id=5, start_s=1.0, translation_m=[0.01, 0.0, 0.0])
    )
    np.testing.assert_allclose(knocked.T_base_tag(5, EYE, 2.0)[:3, 3], [0.51, 0.0, 0.05])
    np.testing.assert_allclose(knocked.T_base_tag(5, EYE, 0.5)[:3, 3], [0.5, 0.0, 0.05])


def test_motion_blur_smears_a_moving_board() -> None:
    model = wrist_model().scaled(640, 360)
    T = board_views(np.random.default_rng(2), 1, (0.5, 0.5))[0]
    sharp = board_scene(
        model, np.eye(4), imaging=Imaging(exposure_s=0.01, read_noise_dn=0, shot_noise_gain=0)
    )
    # a camera on the end effector, moving 1 cm sideways during the exposure
    wrist = SimCamera(camera_id="cam", model=model, parent="ee", T_parent_camera=np.eye(4))
    blurred = Scene(cameras=(wrist,), board=sharp.board, imaging=sharp.imaging)
    T_end = T @ make_T(np.eye(3), [0.01, 0.0, 0.0])  # 1 cm during the exposure: ~15 px
    still = render_frame(blurred, "cam", T, 0.0, np.random.default_rng(0), T_base_ee_end=T)
    moving = render_frame(blurred, "cam", T, 0.0, np.random.default_rng(0), T_base_ee_end=T_end)
    gx = lambda im: float(np.abs(np.diff(im.astype(float), axis=1)).mean())  # noqa: E731
    assert gx(moving) < 0.7 * gx(still)


def test_recording_motion_has_still_normal_and_fast_phases() -> None:
    sc = scenario("tabletop", seed=3, duration_s=60.0)
    traj = sc.trajectory
    assert traj.duration_s >= 60.0
    assert {"still", "normal", "fast"} <= set(traj.phases)
    t = np.arange(0.0, 60.0, 0.1)
    speed = np.array([traj.speed_m_s(x) for x in t])
    phase = np.array([traj.phase(x) for x in t])
    assert speed[phase == "still"].max() < 1e-9
    assert np.mean(speed[phase == "fast"]) > 2.0 * np.mean(speed[phase == "normal"])
    steps = np.array([np.linalg.norm(traj.pose(a)[:3, 3] - traj.pose(a + 1e-3)[:3, 3]) for a in t])
    assert steps.max() < 2e-3  # continuous: never more than 2 m/s


def test_recalibration_poses_see_the_board_with_90_degrees_of_diversity() -> None:
    model = wrist_model()
    w, h = TABLETOP_BOARD.size_m()
    C = T_BASE_BOARD @ make_T(np.diag([1.0, -1.0, -1.0]), [w / 2, h / 2, 0.0])  # z out of print
    poses = recalibration_poses(
        C,
        T_EE_WRIST,
        model,
        np.random.default_rng(0),
        n=15,
        board_points_board=TABLETOP_BOARD.corners_board(),
        T_base_board=T_BASE_BOARD,
    )
    assert len(poses) == 15
    worst = max(
        rotation_angle_rad(a[:3, :3], b[:3, :3])
        for i, a in enumerate(poses)
        for b in poses[i + 1 :]
    )
    assert worst >= np.deg2rad(90)
    scene = Scene(
        cameras=(
            SimCamera(camera_id="wrist", model=model, parent="ee", T_parent_camera=T_EE_WRIST),
        ),
        board=SimBoard(spec=TABLETOP_BOARD, parent="base", T_parent_board=T_BASE_BOARD),
    )
    for T in poses:
        ids, _ = board_corners_px(scene, "wrist", T, 0.0)
        assert len(ids) == TABLETOP_BOARD.n_corners


def test_scenarios_see_their_targets() -> None:
    tt = scenario("tabletop")
    T = tt.trajectory.pose(0.0)
    assert {c.camera_id: c.parent for c in tt.scene.cameras} == {
        "wrist": "ee",
        "overhead": "base",
        "side": "base",
    }
    assert {c.model.model for c in tt.scene.cameras} == {"pinhole", "rational"}
    assert len(board_corners_px(tt.scene, "wrist", T, 0.0)[0]) == TABLETOP_BOARD.n_corners
    for cam in ("overhead", "side"):
        assert set(tag_corners_px(tt.scene, cam, T, 0.0)) >= {0, 1, 2, 3}
    hs = scenario("head-stereo")
    assert hs.scene.camera("right").parent == "left" and not hs.has_robot
    T = hs.trajectory.pose(0.0)
    for cam in ("left", "right"):
        assert len(board_corners_px(hs.scene, cam, T, 0.0)[0]) == TABLETOP_BOARD.n_corners


def test_tabletop_is_the_example_config_rig() -> None:
    """The scenario and config/example.yaml describe the same rig (ids, lenses, mounts, tags)."""
    from pathlib import Path

    from service.config.loader import load_settings

    cfg = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
    rig = load_settings(cfg, {}).rigs[0]
    ideal = tabletop(ideal=True).scene
    for c in rig.cameras:
        cam = ideal.camera(c.id)
        assert (cam.model.width, cam.model.height, cam.model.model) == (c.width, c.height, c.model)
        assert cam.parent == c.parent_frame
        np.testing.assert_allclose(cam.model.K, c.nominal_model().K, atol=1e-9)
        assert c.nominal is not None and c.nominal.T_parent_camera is not None
        np.testing.assert_allclose(cam.T_parent_camera, c.nominal.T_parent_camera.T(), atol=1e-6)
    b = rig.board
    spec = ideal.board.spec if ideal.board is not None else None
    assert spec is not None and (spec.squares_x, spec.squares_y, spec.dictionary) == (
        b.squares_x,
        b.squares_y,
        b.dictionary,
    )
    assert (spec.square_length_m, spec.marker_length_m) == (b.square_length, b.marker_length)
    assert rig.fixed_tags is not None
    for i, pose in rig.fixed_tags.nominal.items():
        np.testing.assert_allclose(ideal.T_base_tag(i, EYE, 0.0), pose.T(), atol=1e-6)
        assert ideal.tag(i).size_m == rig.fixed_tags.size
    assert rig.ee_tag is not None
    ee = ideal.tag(rig.ee_tag.id)
    assert ee.parent == "ee" and ee.size_m == rig.ee_tag.size
    np.testing.assert_allclose(ee.T_parent_tag, rig.ee_tag.T_ee_tag.T(), atol=1e-6)


def test_a_hand_held_board_is_seen_by_both_stereo_cameras_where_the_truth_says() -> None:
    hs = scenario("head-stereo", seed=2)
    t = 3.0
    T_hand = hs.trajectory.pose(t)
    detector = cv2.aruco.CharucoDetector(TABLETOP_BOARD.cv_board())
    for cam in ("left", "right"):
        img = render_frame(hs.scene, cam, T_hand, t, np.random.default_rng(1))
        corners, ids, _, _ = detector.detectBoard(img)
        tid, tpx = board_corners_px(hs.scene, cam, T_hand, t)
        truth = dict(zip(tid.tolist(), tpx, strict=True))
        err = [
            np.linalg.norm(p - truth[i])
            for i, p in zip(ids.ravel(), corners.reshape(-1, 2), strict=True)
        ]
        assert len(err) == TABLETOP_BOARD.n_corners and np.median(err) < 0.1
    T_left = hs.scene.T_base_camera("left", T_hand, t)
    T_right = hs.scene.T_base_camera("right", T_hand, t)
    assert abs(np.linalg.norm((np.linalg.inv(T_left) @ T_right)[:3, 3]) - 0.065) < 1e-3
