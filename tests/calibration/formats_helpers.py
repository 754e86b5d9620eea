"""Cameras for the format tests: the OpenCV tutorial's real intrinsics, three distortion models."""

from __future__ import annotations

import numpy as np

from service.calibration.model import CameraCalibration
from service.geometry import make_T, rvec_to_R
from service.vision.camera import CameraModel

#: The OpenCV ChArUco tutorial camera's K (../shared/data/real/opencv_charuco_tutorial).
K = np.array([[532.80992189, 0.0, 342.4952186], [0.0, 532.93346422, 233.8879292], [0, 0, 1]])
DISTS = {
    "pinhole": [-0.28, 0.029, 0.0012, -0.00014, 0.15],
    "radtan": [-0.28, 0.029, 0.0012, -0.00014, 0.0],  # k3 = 0: what Kalibr can hold
    "rational": [0.1, -0.2, 0.001, -0.002, 0.01, 0.05, -0.03, 0.004],
    "fisheye": [0.02, -0.004, 0.0007, -1e-5],
}


def camera(
    kind: str,
    camera_id: str = "wrist_cam",
    *,
    parent: str = "ee",
    rvec: tuple[float, float, float] = (0.1, -0.2, 0.3),
    t: tuple[float, float, float] = (0.01, 0.02, 0.1),
) -> CameraCalibration:
    model = "pinhole" if kind == "radtan" else kind
    return CameraCalibration(
        camera_id=camera_id,
        serial="1234",
        intrinsics=CameraModel(
            model=model,  # type: ignore[arg-type]
            width=640,
            height=480,
            K=K,
            dist=np.array(DISTS[kind]),
        ),
        parent=parent,
        T_parent_camera=make_T(rvec_to_R(np.array(rvec)), np.array(t)),
        rms_px=0.2131,
        time_offset_s=0.004,
    )


def same_camera(a: CameraCalibration, b: CameraCalibration, *, pose_atol: float = 0.0) -> None:
    """Intrinsics exactly equal; pose within ``pose_atol``; every other field equal."""
    assert (a.camera_id, a.serial, a.parent, a.has_extrinsics) == (
        b.camera_id,
        b.serial,
        b.parent,
        b.has_extrinsics,
    )
    ma, mb = a.intrinsics, b.intrinsics
    assert (ma.model, ma.width, ma.height) == (mb.model, mb.width, mb.height)
    np.testing.assert_array_equal(ma.K, mb.K)
    np.testing.assert_array_equal(ma.dist, mb.dist)
    np.testing.assert_allclose(a.T_parent_camera, b.T_parent_camera, rtol=0, atol=pose_atol)
    assert a.rms_px == b.rms_px and a.time_offset_s == b.time_offset_s
