"""File formats: ROS camera_info, OpenCV FileStorage and calwatch YAML round trips."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from service.calibration import formats
from service.calibration.model import CameraCalibration
from service.errors import BadInput
from service.geometry import make_T, rvec_to_R
from service.vision.camera import CameraModel

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"

DISTS = {
    "pinhole": [-0.28, 0.029, 0.0012, -0.00014, 0.15],
    "rational": [0.1, -0.2, 0.001, -0.002, 0.01, 0.05, -0.03, 0.004],
    "fisheye": [0.02, -0.004, 0.0007, -1e-12],
}


def _cal(model: str) -> CameraCalibration:
    K = np.array([[532.80992189, 0.0, 342.4952186], [0.0, 532.93346422, 233.8879292], [0, 0, 1]])
    return CameraCalibration(
        camera_id="wrist_cam",
        serial="1234",
        intrinsics=CameraModel(
            model=model, width=640, height=480, K=K, dist=np.array(DISTS[model])
        ),  # type: ignore[arg-type]
        parent="ee",
        T_parent_camera=make_T(rvec_to_R(np.array([0.1, -0.2, 0.3])), np.array([0.01, 0.02, 0.1])),
        rms_px=0.2131,
        time_offset_s=0.004,
    )


@pytest.mark.parametrize("model", ["pinhole", "rational", "fisheye"])
def test_ros_round_trip_and_exact_keys(model: str) -> None:
    cal = _cal(model)
    text = formats.to_ros_yaml(cal)
    doc = yaml.safe_load(text)
    assert list(doc) == [
        "image_width",
        "image_height",
        "camera_name",
        "camera_matrix",
        "distortion_model",
        "distortion_coefficients",
        "rectification_matrix",
        "projection_matrix",
    ]
    assert (
        doc["distortion_model"]
        == {"pinhole": "plumb_bob", "rational": "rational_polynomial", "fisheye": "equidistant"}[
            model
        ]
    )
    for key, (r, c) in {
        "camera_matrix": (3, 3),
        "rectification_matrix": (3, 3),
        "projection_matrix": (3, 4),
    }.items():
        assert (doc[key]["rows"], doc[key]["cols"]) == (r, c) and len(doc[key]["data"]) == r * c
        assert all(isinstance(x, float) for x in doc[key]["data"])
    back = formats.from_ros_yaml(
        text, camera_id="wrist_cam", serial="1234", parent="ee", T_parent_camera=cal.T_parent_camera
    )
    np.testing.assert_array_equal(back.intrinsics.K, cal.intrinsics.K)
    np.testing.assert_array_equal(back.intrinsics.dist, cal.intrinsics.dist)
    assert back.intrinsics.model == model and (back.intrinsics.width, back.intrinsics.height) == (
        640,
        480,
    )
    assert formats.load_camera_file(text).camera_id == "wrist_cam"


@pytest.mark.parametrize("model", ["pinhole", "rational", "fisheye"])
def test_opencv_yaml_is_read_by_filestorage(model: str, tmp_path: Path) -> None:
    cal = _cal(model)
    text = formats.to_opencv_yaml(cal)
    assert text.startswith("%YAML:1.0\n---\n") and "!!opencv-matrix" in text
    p = tmp_path / "cam.yml"
    p.write_text(text)
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    d = fs.getNode("distortion_coefficients").mat().reshape(-1)
    assert int(fs.getNode("image_width").real()) == 640
    fs.release()
    np.testing.assert_allclose(K, cal.intrinsics.K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d, cal.intrinsics.dist, rtol=0, atol=1e-12)
    back = formats.load_camera_file(text)
    assert back.intrinsics.model == model and back.parent == "ee" and back.serial == "1234"
    np.testing.assert_allclose(back.T_parent_camera, cal.T_parent_camera, atol=1e-12)
    assert back.rms_px == pytest.approx(0.2131, abs=1e-12)


def test_calwatch_round_trip_is_exact() -> None:
    cal = _cal("rational")
    text = formats.to_calwatch_yaml(cal, extra={"verdict": "good"})
    back = formats.load_camera_file(text)
    assert back.to_json() == cal.to_json()
    assert formats.detect_format(text) == "calwatch"


def test_reads_opencv_tutorial_file_and_capitalised_keys() -> None:
    text = (REAL / "opencv_charuco_tutorial" / "tutorial_camera_charuco.yml").read_text()
    cal = formats.load_camera_file(text, camera_id="tutorial")
    assert cal.intrinsics.fx == pytest.approx(452.5107221963767, abs=1e-9)
    assert cal.intrinsics.dist[4] == pytest.approx(2.954258940681008, abs=1e-12)
    assert cal.rms_px == pytest.approx(0.18234905535936044, abs=1e-12)
    caps = (
        text.replace("camera_matrix", "Camera_Matrix")
        .replace("distortion_coefficients", "Distortion_Coefficients")
        .replace("image_width", "image_Width")
        .replace("image_height", "image_Height")
        .replace("avg_reprojection_error", "Avg_Reprojection_Error")
    )
    cal2 = formats.from_opencv_yaml(caps, camera_id="tutorial")
    np.testing.assert_array_equal(cal2.intrinsics.K, cal.intrinsics.K)
    assert cal2.intrinsics.width == 640


def test_reads_opencv_sample_with_extrinsics() -> None:
    text = (REAL / "opencv_chessboard_stereo" / "left_intrinsics.yml").read_text()
    cal = formats.load_camera_file(text, camera_id="left")
    assert cal.intrinsics.fx == pytest.approx(535.9157, abs=1e-3)
    assert cal.intrinsics.cx == pytest.approx(342.2832, abs=1e-3)


def test_ros_gui_variant_with_opencv_header() -> None:
    cal = _cal("pinhole")
    plain = formats.to_ros_yaml(cal)
    gui = "%YAML:1.0\n---\n" + plain.replace(
        "camera_matrix:\n", "camera_matrix: !!opencv-matrix\n  dt: d\n", 1
    )
    back = formats.load_camera_file(gui)
    np.testing.assert_allclose(back.intrinsics.K, cal.intrinsics.K, atol=1e-12)
    assert formats.detect_format(gui) == "ros"


@pytest.mark.parametrize(
    "text",
    [
        "not: [valid",
        "just a string",
        "foo: 1\n",
        "image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [1, 2]}\ndistortion_coefficients: {rows: 1, cols: 5, data: [0,0,0,0,0]}\nprojection_matrix: {rows: 3, cols: 4, data: []}\n",
    ],
)
def test_bad_files_raise_bad_input(text: str) -> None:
    with pytest.raises(BadInput):
        formats.load_camera_file(text, camera_id="x")
