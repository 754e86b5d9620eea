"""AprilTag detection on rendered frames (service.sim) and on the NASA Swarmathon photos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bench import nasa_photos
from service.geometry import make_T, rvec_to_R
from service.sim.render import render_frame
from service.sim.scene import Scene, SimCamera, SimTag
from service.sim.truth import T_camera_tag, tag_corners_px
from service.vision.apriltag import (
    DetectorConfig,
    TagDetectionFailed,
    detect_tags,
    expected_corners_px,
    to_gray_u8,
)
from service.vision.camera import CameraModel

W, H = 640, 480
SIZE_M = 0.06


def camera(model: str = "pinhole", fx: float = 900.0) -> CameraModel:
    K = np.array([[fx, 0, (W - 1) / 2 + 3.2], [0, fx * 1.001, (H - 1) / 2 - 2.1], [0, 0, 1.0]])
    dist = {
        # a trace of distortion keeps service.sim's ray cache from sharing rays with other
        # same-size pinhole cameras of the suite (it rescales them by K)
        "pinhole": np.array([0.004, 0.0, 0.0, 0.0, 0.0]),
        "rational": np.array([0.25, -0.1, 0.001, -0.0005, 0.01, 0.6, -0.05, 0.05]),
        "fisheye": np.array([0.05, -0.01, 0.003, -0.001]),
    }[model]
    return CameraModel(model=model, width=W, height=H, K=K, dist=dist)  # type: ignore[arg-type]


def tag_scene(cam: CameraModel, seed: int, depth_m: float = 1.0) -> Scene:
    """Two tags about ``depth_m`` in front of a camera at the base origin, tilted at random."""
    rng = np.random.default_rng(seed)
    tags = []
    for i, x in enumerate((-0.1, 0.1)):
        tilt = rng.uniform(0, 0.6) * rng.choice([-1, 1])
        R = rvec_to_R([np.pi, 0, 0]) @ rvec_to_R(
            [tilt, rng.uniform(-0.4, 0.4), rng.uniform(-np.pi, np.pi)]
        )
        t = [x * depth_m + rng.uniform(-0.02, 0.02), rng.uniform(-0.06, 0.06) * depth_m, depth_m]
        tags.append(
            SimTag(tag_id=3 + 4 * i, size_m=SIZE_M, parent="base", T_parent_tag=make_T(R, t))
        )
    return Scene(
        cameras=(SimCamera(camera_id="c", model=cam, parent="base", T_parent_camera=np.eye(4)),),
        tags=tuple(tags),
        table_z_m=None,
        texture_seed=seed,
    )


def render(sc: Scene, seed: int) -> np.ndarray:
    return render_frame(sc, "c", np.eye(4), 0.0, np.random.default_rng(seed))


def truth(sc: Scene) -> dict[int, np.ndarray]:
    return tag_corners_px(sc, "c", np.eye(4), 0.0)


def test_corners_meet_a_tenth_of_a_pixel_in_opencv_order_and_convention() -> None:
    cam = camera()
    errs, offsets = [], []
    for seed in range(6):
        sc = tag_scene(cam, seed)
        gt = truth(sc)
        dets = detect_tags(render(sc, seed), cam, size_m=SIZE_M)
        assert {d.tag_id for d in dets} == set(gt)
        for d in dets:
            e = d.corners_px - gt[d.tag_id]  # (4, 2); a wrong corner order would be a tag side off
            errs.append(np.linalg.norm(e, axis=1))
            offsets.append(e)
    assert np.median(errs) <= 0.1
    # A missed -0.5 px correction would leave a mean offset of (0.5, 0.5).
    assert np.all(np.abs(np.mean(np.concatenate(offsets), axis=0)) < 0.05)


def test_refinement_beats_raw_apriltag_corners() -> None:
    cam = camera()
    raw, refined = [], []
    for seed in range(4):
        sc = tag_scene(cam, 10 + seed)
        gt, img = truth(sc), render(sc, seed)
        for cfg, out in ((DetectorConfig(refine_corners=False), raw), (DetectorConfig(), refined)):
            for d in detect_tags(img, cam, size_m=SIZE_M, cfg=cfg):
                out.append(np.linalg.norm(d.corners_px - gt[d.tag_id], axis=1))
    assert np.median(refined) < 0.8 * np.median(raw)


def test_corner_order_is_opencv_arucos() -> None:
    cam = camera()
    sc = tag_scene(cam, 20)
    img = render(sc, 0)
    aruco = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    )
    corners, ids, _ = aruco.detectMarkers(img)
    theirs = {int(i): c.reshape(4, 2) for i, c in zip(ids.reshape(-1), corners, strict=True)}
    for d in detect_tags(img, cam, size_m=SIZE_M):
        assert np.max(np.linalg.norm(d.corners_px - theirs[d.tag_id], axis=1)) < 1.5


def test_pose_of_a_60mm_tag_at_1m_within_half_a_millimetre() -> None:
    cam = camera()
    t_err, r_err = [], []
    for seed in range(6):
        sc = tag_scene(cam, 30 + seed)
        for d in detect_tags(render(sc, seed), cam, size_m=SIZE_M):
            T = T_camera_tag(sc, "c", d.tag_id, np.eye(4), 0.0)
            t_err.append(1000 * np.linalg.norm(d.T_cam_tag[:3, 3] - T[:3, 3]))
            r_err.append(
                np.degrees(np.linalg.norm(cv2.Rodrigues(d.T_cam_tag[:3, :3].T @ T[:3, :3])[0]))
            )
            assert d.reprojection_error_px < 0.3
    assert np.median(t_err) <= 0.5
    assert np.median(r_err) <= 0.5


@pytest.mark.parametrize("model", ["rational", "fisheye"])
def test_distorted_cameras_go_through_the_camera_model(model: str) -> None:
    cam = camera(model, fx=700.0)
    sc = tag_scene(cam, 40, depth_m=0.7)
    gt = truth(sc)
    dets = detect_tags(render(sc, 1), cam, size_m=SIZE_M)
    assert {d.tag_id for d in dets} == set(gt)
    for d in dets:
        assert np.max(np.linalg.norm(d.corners_px - gt[d.tag_id], axis=1)) < 0.3
        T = T_camera_tag(sc, "c", d.tag_id, np.eye(4), 0.0)
        assert np.linalg.norm(d.T_cam_tag[:3, 3] - T[:3, 3]) < 0.002


def test_predicted_regions_find_tags_in_place_and_fall_back_for_moved_ones() -> None:
    cam = camera()
    sc = tag_scene(cam, 50)
    img = render(sc, 2)
    ids = [t.tag_id for t in sc.tags]
    exact = {
        i: expected_corners_px(cam, T_camera_tag(sc, "c", i, np.eye(4), 0.0), SIZE_M) for i in ids
    }
    dets = detect_tags(img, cam, size_m=SIZE_M, expected_px=exact)
    assert [d.from_roi for d in dets] == [True, True]
    # The second tag is expected 150 px away from where it is: found by the whole-frame search.
    moved = dict(exact)
    moved[ids[1]] = exact[ids[1]] + [150.0, 0.0]
    by_id = {d.tag_id: d for d in detect_tags(img, cam, size_m=SIZE_M, expected_px=moved)}
    assert by_id[ids[0]].from_roi and not by_id[ids[1]].from_roi
    for d in dets:
        np.testing.assert_allclose(by_id[d.tag_id].corners_px, d.corners_px, atol=0.05)


def test_ids_and_per_tag_sizes_filter_detections() -> None:
    cam = camera()
    sc = tag_scene(cam, 60)
    img = render(sc, 3)
    a, b = (t.tag_id for t in sc.tags)
    only_a = detect_tags(img, cam, size_m={a: SIZE_M})
    assert [d.tag_id for d in only_a] == [a]
    doubled = detect_tags(img, cam, size_m=2 * SIZE_M, ids=[b])
    T = T_camera_tag(sc, "c", b, np.eye(4), 0.0)
    assert [d.tag_id for d in doubled] == [b]
    assert doubled[0].T_cam_tag[2, 3] == pytest.approx(2 * T[2, 3], rel=0.01)


def test_colour_and_16_bit_images_give_the_same_tags() -> None:
    cam = camera()
    sc = tag_scene(cam, 70)
    gray = render(sc, 4)
    ref = detect_tags(gray, cam, size_m=SIZE_M)
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    deep = gray.astype(np.uint16) * 257
    for img in (bgr, deep):
        got = detect_tags(img, cam, size_m=SIZE_M)
        assert [d.tag_id for d in got] == [d.tag_id for d in ref]
        for g, r in zip(got, ref, strict=True):
            np.testing.assert_allclose(g.corners_px, r.corners_px, atol=1e-6)


def test_bad_images_say_what_is_wrong() -> None:
    cam = camera()
    with pytest.raises(TagDetectionFailed, match="8- or 16-bit"):
        to_gray_u8(np.zeros((10, 10), np.float32))
    with pytest.raises(TagDetectionFailed, match="at least 8x8"):
        to_gray_u8(np.zeros((4, 4), np.uint8))
    with pytest.raises(TagDetectionFailed, match=r"CameraModel\.scaled"):
        detect_tags(np.zeros((240, 320), np.uint8), cam, size_m=SIZE_M)
    assert detect_tags(np.zeros((H, W), np.uint8), cam, size_m=SIZE_M) == []


@pytest.fixture(scope="module")
def nasa() -> None:
    if not nasa_photos.photos():
        pytest.skip(f"the NASA Swarmathon photos are not at {nasa_photos.NASA} (../shared absent)")


def test_nasa_photos_through_the_daemons_detection_find_46_of_47(nasa: None) -> None:
    """The fixed-camera path the pipeline runs, with the detection settings the daemon ships."""
    found, total, dists = nasa_photos.daemon_found()
    assert total == 47
    assert found >= 46  # measured: 46
    assert np.median(dists) < 0.4  # measured: 0.25 px from upstream's unrefined corners
    # the settings it shipped before (decimate 2, AprilTag's edge refinement) through the
    # same path: measured 33
    old, _, _ = nasa_photos.daemon_found({"decimate": 2, "refine_edges": True})
    assert old <= 40


def test_nasa_photos_whole_frame_with_small_min_tag_px(nasa: None) -> None:
    """With no expected place, min_tag_px decides; 12 px covers these photos' smallest tags."""
    assert nasa_photos.whole_frame_found({"min_tag_px": 12})[0] >= 46  # measured: 46
    assert nasa_photos.whole_frame_found()[0] <= 35  # decimation 2: measured 25


def test_threads_detect_independently() -> None:
    """The detection pool runs detect_tags from several threads: each gets its own detector."""
    from concurrent.futures import ThreadPoolExecutor

    cam = camera()
    scenes = [tag_scene(cam, 80 + k) for k in range(4)]
    images = [render(sc, k) for k, sc in enumerate(scenes)]
    serial = [detect_tags(img, cam, size_m=SIZE_M) for img in images]
    with ThreadPoolExecutor(max_workers=2) as pool:
        parallel = list(pool.map(lambda img: detect_tags(img, cam, size_m=SIZE_M), images * 2))
    for got, want in zip(parallel, serial * 2, strict=True):
        assert [d.tag_id for d in got] == [d.tag_id for d in want]
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g.corners_px, w.corners_px)


def test_12_bit_data_in_16_bit_images_is_scaled_not_darkened() -> None:
    cam = camera()
    sc = tag_scene(cam, 90)
    gray = render(sc, 5)
    ref = detect_tags(gray, cam, size_m=SIZE_M)
    twelve = gray.astype(np.uint16) << 4  # values up to 4080
    assert [d.tag_id for d in detect_tags(twelve, cam, size_m=SIZE_M)] == [d.tag_id for d in ref]
    assert to_gray_u8(twelve).max() == gray.max()


def test_a_tag_expected_out_of_view_does_not_trigger_the_whole_frame_search() -> None:
    cam = camera()
    sc = tag_scene(cam, 50)
    img = render(sc, 2)
    ids = [t.tag_id for t in sc.tags]
    exact = {
        i: expected_corners_px(cam, T_camera_tag(sc, "c", i, np.eye(4), 0.0), SIZE_M) for i in ids
    }
    exact[ids[1]] = exact[ids[1]] + [2000.0, 0.0]
    dets = detect_tags(img, cam, size_m=SIZE_M, expected_px=exact)
    assert [(d.tag_id, d.from_roi) for d in dets] == [(ids[0], True)]
