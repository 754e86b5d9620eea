"""ChArUco detection on the OpenCV tutorial photos, the industrial set and rendered boards."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "calibration"))
from calib_sim import SPEC, render_setup

from service.errors import InvalidImage
from service.vision.charuco import (
    board_pose,
    decode_image,
    detect_charuco,
    detect_frames,
)
from service.vision.targets import CharucoSpec

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
TUTORIAL = REAL / "opencv_charuco_tutorial"
TUTORIAL_BOARD = CharucoSpec(
    squares_x=5, squares_y=7, square_length_m=0.04, marker_length_m=0.02, dictionary="DICT_6X6_250"
)


def test_tutorial_photos_as_the_readme_states() -> None:
    names = [
        "img_00.jpg",
        "img_01.jpg",
        "img_02.jpg",
        "img_03.jpg",
        "chocclusion_original.jpg",
        "singlemarkersoriginal.jpg",
    ]
    imgs = [cv2.imread(str(TUTORIAL / n)) for n in names]
    frames = detect_frames(imgs, TUTORIAL_BOARD, names=names)
    counts = [d.n_corners for d in frames.detections]
    assert frames.names == tuple(names[:5])
    assert counts == [24, 24, 24, 24, 16]
    assert [d.n_markers for d in frames.detections] == [17, 17, 17, 17, 13]
    (drop,) = frames.dropped
    assert drop.name == "singlemarkersoriginal.jpg" and "0 of 24 corners" in drop.reason
    d = frames.detections[0]
    assert d.ids.shape == (24,) and d.corners_px.shape == (24, 2)
    assert np.all(np.diff(d.ids) > 0)


def test_industrial_set_corner_counts() -> None:
    spec = CharucoSpec(
        squares_x=5,
        squares_y=7,
        square_length_m=0.036195,
        marker_length_m=0.018256,
        dictionary="DICT_6X6_250",
    )
    imgs = REAL / "industrial_calibration_charuco_handeye" / "images"
    got = [
        detect_charuco(cv2.imread(str(imgs / f"{i}.png")), spec).n_corners for i in (0, 2, 9, 15)
    ]
    assert got == [24, 4, 13, 9]  # README: 24, 4, 13, 9 for images 0, 2, 9, 15


def test_rendered_corners_match_truth_and_pose() -> None:
    v = render_setup("eye-to-hand", 3, n_poses=4)
    errs = []
    for i, det in enumerate(v.detections()):
        ids, px = v.truth_px(i)
        truth = dict(zip(ids.tolist(), px, strict=True))
        assert det.n_corners >= SPEC.n_corners // 2
        errs += [
            np.linalg.norm(c - truth[k])
            for k, c in zip(det.ids.tolist(), det.corners_px, strict=True)
        ]
        pose = board_pose(det, SPEC, v.camera)
        T_true = np.linalg.inv(v.X_true) @ v.T_base_ee_true[i] @ v.Z_true
        assert (
            np.linalg.norm(pose.T_camera_board[:3, 3] - T_true[:3, 3]) < 2e-3
        )  # 2 mm at 0.3-0.45 m
    assert np.median(errs) < 0.1  # px: the renderer's and detector's error together
    assert np.max(errs) < 0.5


def test_legacy_pattern_is_honoured() -> None:
    # An even number of rows: OpenCV < 4.6 printed these boards differently.
    legacy = CharucoSpec(
        squares_x=7,
        squares_y=6,
        square_length_m=0.035,
        marker_length_m=0.026,
        dictionary="DICT_6X6_250",
        legacy_pattern=True,
    )
    modern = CharucoSpec(
        squares_x=7,
        squares_y=6,
        square_length_m=0.035,
        marker_length_m=0.026,
        dictionary="DICT_6X6_250",
        legacy_pattern=False,
    )
    v = render_setup("eye-to-hand", 5, n_poses=2, spec=legacy)
    for im in v.images:
        assert detect_charuco(im, legacy).n_corners >= legacy.n_corners // 2
        assert detect_charuco(im, modern).n_corners < legacy.n_corners // 2


def test_not_an_image_is_invalid_image() -> None:
    with pytest.raises(InvalidImage, match="not an image"):
        decode_image((TUTORIAL / "README.md").read_bytes(), name="README.md")
    with pytest.raises(InvalidImage):
        detect_charuco(np.zeros((4, 4), np.uint8), TUTORIAL_BOARD)
    img = decode_image((TUTORIAL / "img_00.jpg").read_bytes())
    assert img.shape == (480, 640) and img.dtype == np.uint8
