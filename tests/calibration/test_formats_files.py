"""Camera files in and out: every format round-trips; OpenCV's own files (YAML 1.0 and 1.2, XML,
JSON) are read; intrinsics-only calwatch files are valid; content decides the format."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from formats_helpers import camera, same_camera

from service.calibration import formats
from service.calibration.formats import InvalidCalibrationFile, UnsupportedByFormat
from service.errors import BadInput


@pytest.mark.parametrize(
    ("fmt", "kind"),
    [
        ("calwatch", "pinhole"),
        ("calwatch", "rational"),
        ("calwatch", "fisheye"),
        ("opencv", "pinhole"),
        ("opencv", "rational"),
        ("opencv", "fisheye"),
        ("kalibr", "radtan"),
        ("kalibr", "fisheye"),
        ("mrcal", "pinhole"),
        ("mrcal", "rational"),
    ],
)
def test_round_trip_through_each_format(fmt: str, kind: str) -> None:
    cal = camera(kind)
    text = formats.dump_camera(cal, fmt)  # type: ignore[arg-type]
    assert formats.detect_format(text) == fmt
    back = formats.load_camera_file(text)
    # mrcal stores the pose as a Rodrigues vector: exact to rounding, not to the bit.
    same_camera(back, cal, pose_atol=1e-12 if fmt == "mrcal" else 0.0)


@pytest.mark.parametrize("kind", ["pinhole", "rational", "fisheye"])
def test_ros_round_trip_is_intrinsics_only(kind: str) -> None:
    cal = camera(kind)
    text = formats.dump_camera(cal, "ros")
    assert formats.detect_format(text) == "ros"
    back = formats.load_camera_file(text)
    assert not back.has_extrinsics and back.camera_id == "wrist_cam"
    np.testing.assert_array_equal(back.intrinsics.K, cal.intrinsics.K)
    np.testing.assert_array_equal(back.intrinsics.dist, cal.intrinsics.dist)
    assert "T_parent_camera" not in back.to_json() and "parent" not in back.to_json()


def test_intrinsics_only_calwatch_file_is_valid_and_stays_intrinsics_only() -> None:
    """What `calibrate handeye --intrinsics` and `stereo --left/--right` take."""
    doc = camera("radtan").to_json()
    for k in ("parent", "T_parent_camera", "time_offset_s"):
        del doc[k]
    import yaml

    text = yaml.safe_dump(doc)
    cal = formats.load_camera_file(text)
    assert not cal.has_extrinsics and cal.time_offset_s == 0.0
    np.testing.assert_array_equal(cal.intrinsics.K, camera("radtan").intrinsics.K)
    for fmt in ("calwatch", "opencv", "kalibr", "mrcal"):
        again = formats.load_camera_file(formats.dump_camera(cal, fmt))  # type: ignore[arg-type]
        assert not again.has_extrinsics, fmt
    with pytest.raises(InvalidCalibrationFile, match="parent 'ee' without T_parent_camera"):
        formats.load_camera_file(yaml.safe_dump({**doc, "parent": "ee"}))


def test_pose_in_both_forms_is_read_when_they_agree() -> None:
    from service.config.pose import pose_json

    cal = camera("pinhole")
    doc = cal.to_json()
    doc["T_parent_camera"] = pose_json(cal.T_parent_camera)
    import json

    back = formats.load_camera_file(json.dumps(doc))
    np.testing.assert_allclose(back.T_parent_camera, cal.T_parent_camera, atol=1e-15)
    doc["T_parent_camera"]["translation"] = [0.5, 0.0, 0.0]
    with pytest.raises(InvalidCalibrationFile, match="describe different poses"):
        formats.load_camera_file(json.dumps(doc))


def _filestorage(path: Path, **extra: object) -> str:
    """A calibration written by cv2.FileStorage itself, the keys of OpenCV's calibration sample."""
    cal = camera("pinhole")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("calibration_time", "Sun Dec 20 12:00:00 2026")
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("flags", 0)
    fs.write("camera_matrix", cal.intrinsics.K)
    fs.write("distortion_coefficients", cal.intrinsics.dist.reshape(1, -1))
    fs.write("avg_reprojection_error", 0.2131)
    for k, v in extra.items():
        fs.write(k, v)  # type: ignore[arg-type]
    fs.release()
    return path.read_text()


@pytest.mark.parametrize("suffix", [".yaml", ".xml", ".json"])
def test_reads_what_cv2_filestorage_writes(tmp_path: Path, suffix: str) -> None:
    text = _filestorage(tmp_path / f"cam{suffix}")
    if suffix == ".yaml":
        assert text.startswith("%YAML 1.2") or text.startswith("%YAML:1.0")
    if suffix == ".xml":
        assert text.startswith("<?xml") and "<opencv_storage>" in text
    assert formats.detect_format(text) == "opencv"
    cal = formats.load_camera_file(text, camera_id="cam")
    ref = camera("pinhole")
    assert cal.intrinsics.model == "pinhole" and (cal.intrinsics.width, cal.intrinsics.height) == (
        640,
        480,
    )
    np.testing.assert_array_equal(cal.intrinsics.K, ref.intrinsics.K)
    np.testing.assert_array_equal(cal.intrinsics.dist, ref.intrinsics.dist)
    assert cal.rms_px == 0.2131 and not cal.has_extrinsics


def test_opencv_5_header_and_older_header_both_read(tmp_path: Path) -> None:
    text = _filestorage(tmp_path / "cam.yml")
    body = text.split("\n", 1)[1]
    for header in ("%YAML 1.2", "%YAML:1.0", ""):
        cal = formats.load_camera_file(f"{header}\n{body}" if header else body, camera_id="c")
        assert cal.intrinsics.fx == camera("pinhole").intrinsics.fx


def test_filestorage_rational_and_fisheye_markers(tmp_path: Path) -> None:
    rational = camera("rational").intrinsics.dist
    padded = np.concatenate([rational, np.zeros(6)]).reshape(1, -1)  # OpenCV's 14
    p = tmp_path / "r14.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", camera("rational").intrinsics.K)
    fs.write("distortion_coefficients", padded)
    fs.release()
    cal = formats.load_camera_file(p.read_text(), camera_id="c")
    assert cal.intrinsics.model == "rational"
    np.testing.assert_array_equal(cal.intrinsics.dist, rational)
    # Thin-prism terms are not dropped silently.
    padded[0, 9] = 1e-3
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", camera("rational").intrinsics.K)
    fs.write("distortion_coefficients", padded)
    fs.release()
    with pytest.raises(InvalidCalibrationFile, match="thin-prism"):
        formats.load_camera_file(p.read_text(), camera_id="c")
    # The tutorial's fisheye_model flag.
    fe = camera("fisheye")
    p2 = tmp_path / "f.xml"
    fs = cv2.FileStorage(str(p2), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("fisheye_model", 1)
    fs.write("camera_matrix", fe.intrinsics.K)
    fs.write("distortion_coefficients", fe.intrinsics.dist.reshape(-1, 1))
    fs.release()
    cal = formats.load_camera_file(p2.read_text(), camera_id="c")
    assert cal.intrinsics.model == "fisheye"
    np.testing.assert_array_equal(cal.intrinsics.dist, fe.intrinsics.dist)


def test_interactive_calibration_app_keys(tmp_path: Path) -> None:
    """opencv_interactive-calibration writes cameraMatrix, dist_coeffs, cameraResolution."""
    cal = camera("pinhole")
    p = tmp_path / "cam.xml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("calibrationDate", "today")
    fs.write("framesCount", 20)
    fs.write("cameraResolution", np.array([[640, 480]], dtype=np.int32))
    fs.write("cameraMatrix", cal.intrinsics.K)
    fs.write("dist_coeffs", cal.intrinsics.dist.reshape(-1, 1))
    fs.write("avg_reprojection_error", 0.3)
    fs.release()
    back = formats.load_camera_file(p.read_text(), camera_id="c")
    assert (back.intrinsics.width, back.intrinsics.height) == (640, 480)
    np.testing.assert_array_equal(back.intrinsics.K, cal.intrinsics.K)


def test_formats_refuse_what_they_cannot_hold() -> None:
    with pytest.raises(UnsupportedByFormat, match=r"rational model .* Kalibr.*mrcal"):
        formats.dump_camera(camera("rational"), "kalibr")
    with pytest.raises(UnsupportedByFormat, match=r"k3 = 0.15.*Kalibr"):
        formats.dump_camera(camera("pinhole"), "kalibr")
    with pytest.raises(UnsupportedByFormat, match=r"mrcal has no lens model.*fisheye.*kalibr"):
        formats.dump_camera(camera("fisheye"), "mrcal")
    import dataclasses

    cal = camera("radtan")
    K = cal.intrinsics.K.copy()
    K[0, 1] = 0.5
    skewed = dataclasses.replace(cal, intrinsics=dataclasses.replace(cal.intrinsics, K=K))
    for fmt in ("kalibr", "mrcal"):
        with pytest.raises(UnsupportedByFormat, match="skew"):
            formats.dump_camera(skewed, fmt)  # type: ignore[arg-type]
    with pytest.raises(UnsupportedByFormat, match="holds one camera"):
        formats.dump_cameras([camera("radtan", "a"), camera("radtan", "b")], "mrcal")


@pytest.mark.parametrize(
    "text",
    [
        "",
        "<opencv_storage><camera_matrix>",
        "{'lensmodel': 'LENSMODEL_OPENCV5', 'intrinsics': [1, 2]",
        "{'lensmodel': 'LENSMODEL_SPLINED_STEREOGRAPHIC_order=3', 'intrinsics': [1,2,3,4],"
        " 'imagersize': [640, 480], 'extrinsics': [0,0,0,0,0,0]}",
        "cam0: {camera_model: omni, intrinsics: [0.8, 833.0, 830.3, 373.8, 253.7],"
        " distortion_model: radtan, distortion_coeffs: [0, 0, 0, 0], resolution: [752, 480]}",
        # Found by mutating files: OpenCV refusing a node while it is read, a non-number.
        "%YAML 1.2\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n"
        "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 320. ]\n",
        "{'lensmodel': 'LENSMODEL_OPENCV4', 'intrinsics': [500, 500, 320, 240, 0, 0, 0, 0],"
        " 'extrinsics': [0, 0, 0, 0, 0, 0], 'imagersize': [640, 480],"
        " 'calwatch': {'camera_id': 'c', 'rms_px': 'None'}}",
        "[" * 2000,
        "{" * 2000,
    ],
)
def test_unreadable_files_are_bad_input(text: str) -> None:
    with pytest.raises(BadInput):
        formats.load_camera_files(text)
