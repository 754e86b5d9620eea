"""Kalibr camchains: read as Kalibr writes them (its CameraChainParameters through yaml.dump),
the T_cn_cnm1 chain becoming camera parents; a version written and read back."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import yaml
from formats_helpers import camera, same_camera

from service.calibration import formats
from service.calibration.formats import InvalidCalibrationFile, UnsupportedByFormat
from service.geometry import invert, make_T, rvec_to_R

#: The Kalibr wiki's camchain example (EuRoC's cam0 intrinsics, cam1's T_cn_cnm1 as printed).
WIKI_T_C1_C0 = [
    [0.99998854, 0.00216014, 0.00427195, -0.11003785],
    [-0.00221074, 0.99992702, 0.01187697, 0.00045792],
    [-0.00424598, -0.01188627, 0.99992034, -0.00064487],
    [0.0, 0.0, 0.0, 1.0],
]


def _kalibr_camera(intr: list[float], dist_model: str, coeffs: list[float]) -> dict[str, Any]:
    """What Kalibr's CameraParameters setters leave in ``data``."""
    return {
        "camera_model": "pinhole",
        "intrinsics": [float(v) for v in intr],
        "distortion_model": dist_model,
        "distortion_coeffs": [float(v) for v in coeffs],
        "resolution": [752, 480],
    }


def _kalibr_chain(flow: bool | None) -> tuple[str, np.ndarray, np.ndarray]:
    """A three-camera chain as ``CameraChainParameters.writeYaml`` dumps it (``yaml.dump(data)``:
    block style on PyYAML >= 5.1, flow leaves on the PyYAML 3 of ROS melodic)."""
    T_c1_c0 = np.array(WIKI_T_C1_C0)
    T_c2_c1 = make_T(rvec_to_R([0.0, 0.3, 0.01]), [-0.2, 0.01, 0.03])
    data: dict[str, Any] = {}
    for n, (intr, dm, dc) in enumerate(
        [
            (
                [458.654, 457.296, 367.215, 248.375],
                "radtan",
                [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05],
            ),
            (
                [457.587, 456.134, 379.999, 255.238],
                "radtan",
                [-0.28368365, 0.07451284, -0.00010473, -3.5559070e-05],
            ),
            ([380.1, 380.4, 376.2, 240.3], "equidistant", [-0.013, 0.021, -0.018, 0.005]),
        ]
    ):
        cam = _kalibr_camera(intr, dm, dc)
        cam["rostopic"] = f"/cam{n}/image_raw"
        cam["cam_overlaps"] = [k for k in range(3) if k != n]
        if n == 1:
            cam["T_cn_cnm1"] = T_c1_c0.tolist()
        if n == 2:
            cam["T_cn_cnm1"] = T_c2_c1.tolist()
        data[f"cam{n}"] = cam
    text = yaml.dump(data) if flow is False else yaml.dump(data, default_flow_style=None)
    return text, T_c1_c0, T_c2_c1


@pytest.mark.parametrize("flow", [False, None])
def test_reads_a_camchain_as_kalibr_writes_it(flow: bool | None) -> None:
    text, T_c1_c0, T_c2_c1 = _kalibr_chain(flow)
    assert text.startswith("cam0:\n  cam_overlaps:")  # Kalibr's sorted keys
    assert formats.detect_format(text) == "kalibr"
    cams = formats.load_camera_files(text)
    assert [c.camera_id for c in cams] == ["cam0", "cam1", "cam2"]
    c0, c1, c2 = cams
    assert not c0.has_extrinsics
    assert (c1.parent, c2.parent) == ("cam0", "cam1")
    # camN's parent is cam(N-1), T_parent_camera = inv(T_cn_cnm1).
    np.testing.assert_allclose(c1.T_parent_camera, invert(T_c1_c0), atol=1e-15)
    np.testing.assert_allclose(c2.T_parent_camera, invert(T_c2_c1), atol=1e-15)
    assert c0.intrinsics.model == "pinhole" and c2.intrinsics.model == "fisheye"
    assert c0.intrinsics.fx == 458.654 and c0.intrinsics.cy == 248.375
    np.testing.assert_array_equal(
        c0.intrinsics.dist, [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0]
    )
    np.testing.assert_array_equal(c2.intrinsics.dist, [-0.013, 0.021, -0.018, 0.005])
    assert (c0.intrinsics.width, c0.intrinsics.height) == (752, 480)
    # One camera of the chain, by its Kalibr name.
    assert formats.load_camera_file(text, camera_id="cam1").parent == "cam0"
    with pytest.raises(InvalidCalibrationFile, match="holds 3 cameras"):
        formats.load_camera_file(text)


def test_wiki_layout_with_imu_keys_and_an_inline_camera() -> None:
    text = """cam0:
  camera_model: pinhole
  intrinsics: [461.629, 460.152, 362.680, 246.049]
  distortion_model: radtan
  distortion_coeffs: [-0.27695497, 0.06712482, 0.00087538, 0.00011556]
  T_cam_imu:
  - [0.01779318, 0.99967549,-0.01822936, 0.07008565]
  - [-0.9998017, 0.01795239, 0.00860714,-0.01771023]
  - [0.00893160, 0.01807260, 0.99979678, 0.00399246]
  - [0.0, 0.0, 0.0, 1.0]
  timeshift_cam_imu: -8.121e-05
  rostopic: /cam0/image_raw
  resolution: [752, 480]
"""
    (cal,) = formats.load_camera_files(text)
    assert cal.camera_id == "cam0" and cal.intrinsics.fx == 461.629
    inline = yaml.safe_dump(yaml.safe_load(text)["cam0"])
    assert formats.load_camera_file(inline).intrinsics.cx == 362.680
    omni = text.replace("camera_model: pinhole", "camera_model: omni")
    with pytest.raises(InvalidCalibrationFile, match="omni-radtan model has no calwatch"):
        formats.load_camera_files(omni)


def test_a_version_through_a_camchain_and_back() -> None:
    """A stereo head on the base, a wrist camera: the chain where rigid, calwatch's block for the
    rest; every camera comes back as it was."""
    left = camera("radtan", "left", parent="base", t=(0.5, 0.1, 1.0))
    right = camera("fisheye", "right", parent="left", rvec=(0.01, 0.02, 0.0), t=(0.06, 0, 0))
    wrist = camera("radtan", "wrist", parent="ee")
    text = formats.dump_cameras([wrist, right, left], "kalibr")
    raw = yaml.safe_load(text)
    assert list(raw) == ["cam0", "cam1", "cam2"]
    # wrist alone on ee, then left before its child right; only right has a chain link.
    assert [raw[k]["rostopic"] for k in raw] == [
        "/wrist/image_raw",
        "/left/image_raw",
        "/right/image_raw",
    ]
    assert "T_cn_cnm1" not in raw["cam1"]
    np.testing.assert_allclose(raw["cam2"]["T_cn_cnm1"], invert(right.T_parent_camera), atol=1e-15)
    back = {c.camera_id: c for c in formats.load_camera_files(text)}
    for c in (left, right, wrist):
        same_camera(back[c.camera_id], c)
    # Kalibr's own reader sees only its keys: drop calwatch's blocks and the chain still holds.
    for k in raw:
        del raw[k]["calwatch"]
    plain = formats.load_camera_files(yaml.safe_dump(raw))
    assert [c.camera_id for c in plain] == ["wrist", "left", "right"]
    assert plain[2].parent == "left"
    np.testing.assert_allclose(plain[2].T_parent_camera, right.T_parent_camera, atol=1e-12)
    # An edited chain that contradicts the calwatch block is refused, not silently resolved.
    raw2 = yaml.safe_load(text)
    raw2["cam2"]["T_cn_cnm1"][0][3] += 0.01
    with pytest.raises(InvalidCalibrationFile, match="disagree"):
        formats.load_camera_files(yaml.safe_dump(raw2))


def test_a_camchain_refuses_the_rational_model_by_name() -> None:
    with pytest.raises(UnsupportedByFormat, match="overhead: its rational model") as e:
        formats.dump_cameras([camera("radtan", "wrist"), camera("rational", "overhead")], "kalibr")
    assert "mrcal (LENSMODEL_OPENCV8)" in e.value.message
