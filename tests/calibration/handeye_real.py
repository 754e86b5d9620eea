"""Every real hand-eye set on this machine, loaded for ``calibrate_handeye``: robot poses,
detections, intrinsics, board, setup and the published estimate (None where there is none).

Sets: ROS-Industrial's ChArUco set (``../shared/data/real``; its only published pose is the
initial guess), and ViSP's Franka eye-in-hand (chessboard) and eye-to-hand (one AprilTag) sets
(``tests/data/real``; ViSP's own estimate on the same files). A set whose folder is absent is
left out; ``available()`` names the ones present. MoveIt's pose pairs have no images: see
``moveit_pose_pairs``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from service.geometry import T_from_quat_xyzw, T_from_rvec_tvec
from service.vision.apriltag import detect_tags
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, detect_charuco, drop_reason
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]
ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT / ".." / "shared" / "data" / "real"
DATA = ROOT / "tests" / "data" / "real"


@dataclass(frozen=True, kw_only=True)
class HandEyeSet:
    """One real set. T_base_ee and detections: one each per view, same order."""

    name: str
    setup: str
    T_base_ee: list[Array] = field(repr=False)
    detections: list[CharucoDetection] = field(repr=False)
    camera: CameraModel = field(repr=False)
    spec: CharucoSpec
    published_X: Array | None = field(repr=False)
    published_what: str


def _imread(path: Path) -> NDArray[np.uint8]:
    img = cv2.imread(str(path))
    if img is None:
        raise ValueError(f"{path}: not an image")
    return np.asarray(img, dtype=np.uint8)


def _pinhole(c: dict[str, float]) -> CameraModel:
    return CameraModel(
        model="pinhole",
        width=int(c["width"]),
        height=int(c["height"]),
        K=np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]]),
        dist=np.zeros(5),
    )


def industrial() -> HandEyeSet:
    """ROS-Industrial: 16 views, 14 with at least half the 24 corners (the others dropped)."""
    d = SHARED / "industrial_calibration_charuco_handeye"
    spec = CharucoSpec(
        squares_x=5,
        squares_y=7,
        square_length_m=0.036195,
        marker_length_m=0.018256,
        dictionary="DICT_6X6_250",
    )
    cam = _pinhole(
        {"width": 1600, "height": 1200, "fx": 1352.02747, "fy": 1356.14287, "cx": 789.67065}
        | {"cy": 627.2995}
    )
    Ts, dets = [], []
    for e in yaml.safe_load((d / "cal_data.yaml").read_text())["data"]:
        p = yaml.safe_load((d / e["pose"]).read_text())
        det = detect_charuco(_imread(d / e["image"]), spec)
        if drop_reason(det, spec, 0.5) is None:
            Ts.append(
                T_from_quat_xyzw([p["x"], p["y"], p["z"]], [p["qx"], p["qy"], p["qz"], p["qw"]])
            )
            dets.append(det)
    guess = T_from_quat_xyzw(
        [-0.019646, 1.27843, 0.283965], [-0.048080, -0.558686, 0.827604, -0.025104]
    )
    return HandEyeSet(
        name="industrial_calibration_charuco_handeye",
        setup="eye-to-hand",
        T_base_ee=Ts,
        detections=dets,
        camera=cam,
        spec=spec,
        published_X=guess,
        published_what="upstream's initial guess (cal_data.yaml), not a result",
    )


def _visp_pose(d: Path, i: int) -> Array:
    v = np.array(yaml.safe_load((d / f"franka_pose_rPe_{i}.yaml").read_text())["data"]).ravel()
    return T_from_rvec_tvec(v[3:], v[:3])  # ViSP pose vector: t (m), theta-u (rad)


def visp_eye_in_hand() -> HandEyeSet:
    """ViSP Franka eye-in-hand: 8 views of a 9x6 chessboard (corners as a 10x7 ChArUco)."""
    from real_sets import chessboard_detection, chessboard_spec

    d = DATA / "visp_franka_eye_in_hand"
    exp = json.loads((d / "expected.json").read_text())
    return HandEyeSet(
        name="visp_franka_eye_in_hand",
        setup="eye-in-hand",
        T_base_ee=[_visp_pose(d, i) for i in range(1, 9)],
        detections=[
            chessboard_detection(d / f"franka_image-{i}.png", (9, 6), 11, 0.001)
            for i in range(1, 9)
        ],
        camera=_pinhole(exp["camera"]),
        spec=chessboard_spec((9, 6), exp["board"]["square_length_m"]),
        published_X=np.array(exp["T_ee_camera"]),
        published_what="ViSP's eMc on the same files",
    )


def visp_eye_to_hand() -> HandEyeSet:
    """ViSP Franka eye-to-hand: 8 views of one 48 mm AprilTag (corners as a 3x3 ChArUco)."""
    from real_sets import TAG_AS_BOARD_IDS

    d = DATA / "visp_franka_eye_to_hand"
    exp = json.loads((d / "expected.json").read_text())
    size = exp["tag"]["size_m"]
    cam = _pinhole(exp["camera"])
    dets = []
    for i in range(1, 9):
        tags = detect_tags(_imread(d / f"franka_image-{i}.png"), cam, size_m=size)
        tag = next(t for t in tags if t.tag_id == exp["tag"]["id"])
        dets.append(
            CharucoDetection(
                ids=TAG_AS_BOARD_IDS,
                corners_px=tag.corners_px.copy(),
                n_markers=1,
                image_size=(cam.width, cam.height),
            )
        )
    return HandEyeSet(
        name="visp_franka_eye_to_hand",
        setup="eye-to-hand",
        T_base_ee=[_visp_pose(d, i) for i in range(1, 9)],
        detections=dets,
        camera=cam,
        spec=CharucoSpec(
            squares_x=3,
            squares_y=3,
            square_length_m=size,
            marker_length_m=size / 2,
            dictionary="DICT_4X4_50",
        ),
        published_X=np.array(exp["T_base_camera"]),
        published_what="ViSP's rMc on the same files",
    )


#: Loader per set name, with the folder whose presence it needs.
LOADERS: dict[str, tuple[Path, Callable[[], HandEyeSet]]] = {
    "industrial_calibration_charuco_handeye": (
        SHARED / "industrial_calibration_charuco_handeye",
        industrial,
    ),
    "visp_franka_eye_in_hand": (DATA / "visp_franka_eye_in_hand", visp_eye_in_hand),
    "visp_franka_eye_to_hand": (DATA / "visp_franka_eye_to_hand", visp_eye_to_hand),
}


def available() -> list[str]:
    """Names of the image hand-eye sets whose folders are on this machine."""
    return [n for n, (p, _) in LOADERS.items() if p.is_dir()]


def moveit_pose_pairs() -> tuple[list[Array], list[Array]] | None:
    """MoveIt's 50 eye-to-hand pose pairs (T_base_ee, T_camera_board), or None when absent."""
    p = SHARED / "moveit_calibration_handeye" / "pose_samples.json"
    if not p.is_file():
        return None
    samples = json.loads(p.read_text())
    return [np.array(s[0]) for s in samples], [np.array(s[1]) for s in samples]


#: MoveIt's published camera pose in the base frame (handeye_solver_test.cpp), to 1 mm.
MOVEIT_PUBLISHED_T = np.array([0.659, -0.249, 0.830])
