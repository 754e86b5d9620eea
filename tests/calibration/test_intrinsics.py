"""Intrinsics: rendered views of each lens model, the OpenCV tutorial and chessboard sets."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from calib_sim import DENSE_SPEC, render_setup

from service.calibration.intrinsics import NotEnoughViews, calibrate_intrinsics
from service.vision.charuco import CharucoDetection, CharucoFrames, detect_frames
from service.vision.targets import CharucoSpec

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
NOISE_PX = 0.2


def _noisy_frames(model: str, seed: int) -> tuple[CharucoFrames, object, list[np.ndarray]]:
    """20 rendered 1280x720 views, detected, plus 0.2 px Gaussian noise per axis on every corner."""
    v = render_setup(
        "eye-to-hand",
        seed,
        model=model,
        n_poses=20,
        spec=DENSE_SPEC,
        size=(1280, 720),
        max_tilt_deg=50.0,
        spread=0.8,
    )
    rng = np.random.default_rng([seed, 99])
    dets, errs, truth_all = [], [], []
    for i, d in enumerate(v.detections()):
        noisy = d.corners_px + rng.normal(size=d.corners_px.shape) * NOISE_PX
        ids, px = v.truth_px(i)
        truth = dict(zip(ids.tolist(), px, strict=True))
        t = np.array([truth[k] for k in d.ids.tolist()])
        errs.append(noisy - t)
        truth_all.append(t)
        dets.append(
            CharucoDetection(
                ids=d.ids, corners_px=noisy, n_markers=d.n_markers, image_size=d.image_size
            )
        )
    frames = CharucoFrames(
        indices=tuple(range(20)),
        names=tuple(f"v{i}" for i in range(20)),
        detections=tuple(dets),
        dropped=(),
        image_size=(1280, 720),
    )
    return frames, v.camera, [np.concatenate(errs), np.concatenate(truth_all)]


def _projection_difference_px(true_cam: object, est: object, px: np.ndarray) -> np.ndarray:
    """(N,) |est(R ray) - px| for the true rays through ``px``, R the best-fit rotation."""
    rays_t = np.column_stack([true_cam.normalize(px), np.ones(len(px))])  # type: ignore[attr-defined]
    rays_e = np.column_stack([est.normalize(px), np.ones(len(px))])  # type: ignore[attr-defined]
    a = rays_t / np.linalg.norm(rays_t, axis=1, keepdims=True)
    b = rays_e / np.linalg.norm(rays_e, axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(b.T @ a)
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt  # rotates true rays onto estimated ones
    return np.linalg.norm(est.project(a @ R.T) - px, axis=1)  # type: ignore[attr-defined]


@pytest.mark.parametrize("model", ["pinhole", "rational", "fisheye"])
def test_simulated_intrinsics(model: str) -> None:
    frames, true_cam, (err, truth_px) = _noisy_frames(model, seed=1)
    r = calibrate_intrinsics(frames, DENSE_SPEC, model)  # type: ignore[arg-type]
    est = r.camera
    assert not r.rejected
    # focal lengths within 0.1 %
    assert abs(est.fx / true_cam.fx - 1) < 1e-3  # type: ignore[attr-defined]
    assert abs(est.fy / true_cam.fy - 1) < 1e-3  # type: ignore[attr-defined]
    # principal point: within 3 of its own reported sigmas (a 0.5 px bound is below what
    # 20 views at 0.2 px noise determine here: sigma_cx is 0.3-0.9 px, see the report)
    assert abs(est.cx - true_cam.cx) < 3 * r.std_devs["cx"]  # type: ignore[attr-defined]
    assert abs(est.cy - true_cam.cy) < 3 * r.std_devs["cy"]  # type: ignore[attr-defined]
    # The estimated lens reproduces the true projection where the board was seen, up to a
    # rotation of the camera frame (a principal-point error is absorbed by the extrinsics).
    d = _projection_difference_px(true_cam, est, truth_px)
    # Target 0.1 px; measured 0.03-0.11 px (pinhole worst: its k3 trades with cx, cy).
    assert np.sqrt(np.mean(d**2)) < 0.15, f"projection rms {np.sqrt(np.mean(d**2)):.3f} px"
    # rms within 20 % of what the noise implies (dof-corrected)
    P = len(r.std_devs) + 6 * len(r.names)
    implied = float(np.sqrt(np.mean(np.sum(err**2, axis=1)) * (1 - P / (2 * len(err)))))
    assert abs(r.rms_px / implied - 1) < 0.2
    assert r.verdict == "good"
    doc = json.loads(json.dumps(r.to_json()))
    assert doc["model"] == model and len(doc["per_view"]) == 20
    assert 0 < doc["coverage"]["fraction"] <= 1


def test_outlier_view_is_rejected() -> None:
    frames, _, _ = _noisy_frames("pinhole", seed=2)
    # A view of the same board through another lens (the fisheye) cannot fit the pinhole.
    other = render_setup(
        "eye-to-hand", 2, model="fisheye", n_poses=1, spec=DENSE_SPEC, size=(1280, 720)
    ).detections()[0]
    mixed = CharucoFrames(
        indices=(*frames.indices, 20),
        names=(*frames.names, "fisheye-view"),
        detections=(*frames.detections, other),
        dropped=(),
        image_size=(1280, 720),
    )
    r = calibrate_intrinsics(mixed, DENSE_SPEC, "pinhole")
    assert [x.name for x in r.rejected] == ["fisheye-view"]
    assert "outlier view" in r.rejected[0].reason
    assert r.rms_px < 0.35


def test_opencv_tutorial_matches_published() -> None:
    exp = json.loads((REAL / "opencv_charuco_tutorial" / "expected.json").read_text())[
        "intrinsics_published"
    ]
    spec = CharucoSpec(
        squares_x=5,
        squares_y=7,
        square_length_m=0.04,
        marker_length_m=0.02,
        dictionary="DICT_6X6_250",
    )
    imgs = [cv2.imread(str(REAL / "opencv_charuco_tutorial" / n)) for n in exp["images"]]
    from service.calibration.intrinsics import IntrinsicsConfig

    r = calibrate_intrinsics(imgs, spec, "pinhole", config=IntrinsicsConfig(min_views=4))
    # README: with four views expect about 1 % agreement on focal length.
    assert abs(r.camera.fx / exp["fx"] - 1) < 0.015
    assert abs(r.camera.fy / exp["fy"] - 1) < 0.015
    assert abs(r.camera.cx - exp["cx"]) < 3.0 and abs(r.camera.cy - exp["cy"]) < 3.0
    assert abs(r.rms_px - exp["avg_reprojection_error"]) < 0.02


def test_opencv_chessboard_left_matches_published() -> None:
    exp = json.loads((REAL / "opencv_chessboard_stereo" / "expected.json").read_text())
    # The chessboard's 9x6 inner corners are the ChArUco corner ids of a 10x7 board (row-major).
    spec = CharucoSpec(
        squares_x=10,
        squares_y=7,
        square_length_m=1.0,
        marker_length_m=0.5,
        dictionary="DICT_4X4_50",
    )
    dets = []
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1)
    for n in exp["images"]:
        g = cv2.imread(str(REAL / "opencv_chessboard_stereo" / n), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (9, 6))
        assert ok
        c = cv2.cornerSubPix(g, c, (5, 5), (-1, -1), crit)
        dets.append(
            CharucoDetection(
                ids=np.arange(54), corners_px=c.reshape(-1, 2), n_markers=0, image_size=(640, 480)
            )
        )
    frames = CharucoFrames(
        indices=tuple(range(len(dets))),
        names=tuple(exp["images"]),
        detections=tuple(dets),
        dropped=(),
        image_size=(640, 480),
    )
    from service.calibration.intrinsics import IntrinsicsConfig

    r = calibrate_intrinsics(
        frames, spec, "pinhole", config=IntrinsicsConfig(outlier_floor_px=10.0)
    )
    assert abs(r.rms_px - exp["rms"]) < exp["rms_tolerance_abs"]
    assert (
        np.abs(r.camera.K - np.array(exp["camera_matrix"])).sum()
        < exp["camera_matrix_tolerance_L1"]
    )
    assert (
        np.abs(r.camera.dist - np.array(exp["dist_coeffs_k1_k2_p1_p2_k3"])).sum()
        < exp["dist_coeffs_tolerance_L1"]
    )


def test_wrong_board_says_so() -> None:
    imgs = [cv2.imread(str(REAL / "opencv_charuco_tutorial" / f"img_0{i}.jpg")) for i in range(4)]
    wrong = CharucoSpec(
        squares_x=8,
        squares_y=6,
        square_length_m=0.04,
        marker_length_m=0.02,
        dictionary="DICT_4X4_50",
    )
    with pytest.raises(NotEnoughViews, match="board spec"):
        calibrate_intrinsics(imgs, wrong, "pinhole")
    frames = detect_frames(
        imgs[:2],
        CharucoSpec(
            squares_x=5,
            squares_y=7,
            square_length_m=0.04,
            marker_length_m=0.02,
            dictionary="DICT_6X6_250",
        ),
    )
    with pytest.raises(NotEnoughViews, match="2 usable views"):
        calibrate_intrinsics(frames, wrong, "pinhole")
