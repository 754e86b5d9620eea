"""The real stereo sets, loaded for ``test_stereo`` and ``bench/bench_stereo``: two cameras,
their pairs of chessboard detections and the board (a chessboard's inner corners are the corner
ids of a ChArUco board one square larger each way, row-major).

- ``opencv_chessboard_stereo`` (``../shared/data/real``) and ``bouguet_stereo_example5``
  (``tests/data/real``): the same 13 pairs (9x6 inner corners), each camera calibrated on its
  own views (pinhole); squares 25 mm (the sample's ``left_intrinsics.yml``) and 30 mm (Bouguet).
- ``ros_fisheye_stereo`` (``tests/data/real``): 12 pairs through two fisheye lenses (6x8 inner
  corners, square not recorded: 1 unit here), with the published intrinsics (``ost.txt``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from real_sets import chessboard_spec

from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, CharucoFrames
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]
DATA = Path(__file__).resolve().parents[1] / "data" / "real"
SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
_CRIT = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1)
_NAMES_13 = [f"{i:02d}" for i in [*range(1, 10), *range(11, 15)]]


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class StereoSet:
    """left, right: the cameras; pairs: (left, right) detections; covariances: each camera's
    intrinsics covariance when calibrated here (None with published intrinsics)."""

    name: str
    left: CameraModel
    right: CameraModel
    pairs: list[tuple[CharucoDetection, CharucoDetection]] = field(repr=False)
    spec: CharucoSpec
    covariances: tuple[Array | None, Array | None] = (None, None)


def chessboard(path: Path, inner: tuple[int, int], win: int = 5) -> Array:
    """(N, 2) inner corners of a chessboard photo (findChessboardCorners + cornerSubPix)."""
    g = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    ok, c = cv2.findChessboardCorners(g, inner)
    if not ok:
        raise RuntimeError(f"no {inner} chessboard in {path}")
    c = cv2.cornerSubPix(g, c, (win, win), (-1, -1), _CRIT)
    return np.asarray(c, dtype=np.float64).reshape(-1, 2)


def _det(px: Array, size: tuple[int, int]) -> CharucoDetection:
    return CharucoDetection(ids=np.arange(len(px)), corners_px=px, n_markers=0, image_size=size)


def _calibrated_pair(name: str, d: Path, square: float) -> StereoSet | None:
    from service.calibration.intrinsics import IntrinsicsConfig, calibrate_intrinsics

    if not d.is_dir():
        return None
    spec = chessboard_spec((9, 6), square)
    cams, covs, dets = [], [], []
    for side in ("left", "right"):
        ds = [_det(chessboard(d / f"{side}{n}.jpg", (9, 6)), (640, 480)) for n in _NAMES_13]
        frames = CharucoFrames(
            indices=tuple(range(len(ds))),
            names=tuple(_NAMES_13),
            detections=tuple(ds),
            dropped=(),
            image_size=(640, 480),
        )
        cal = calibrate_intrinsics(
            frames, spec, "pinhole", config=IntrinsicsConfig(outlier_floor_px=10.0)
        )
        cams.append(cal.camera)
        covs.append(cal.covariance)
        dets.append(ds)
    return StereoSet(
        name=name,
        left=cams[0],
        right=cams[1],
        pairs=list(zip(dets[0], dets[1], strict=True)),
        spec=spec,
        covariances=(covs[0], covs[1]),
    )


def opencv_chessboard_stereo() -> StereoSet | None:
    return _calibrated_pair("opencv_chessboard_stereo", SHARED / "opencv_chessboard_stereo", 0.025)


def bouguet_stereo_example5() -> StereoSet | None:
    return _calibrated_pair("bouguet_stereo_example5", DATA / "bouguet_stereo_example5", 0.030)


def ros_fisheye_stereo() -> StereoSet | None:
    """The ROS fisheye pairs with the published K, D. The 6x8 board looks the same turned by
    180 deg, so where the right image's corners run opposite to the left's (the cameras are
    nearly parallel) they are reversed."""
    d = DATA / "ros_fisheye_stereo"
    if not d.is_dir():
        return None
    exp = json.loads((d / "expected.json").read_text())
    size = (int(exp["image_size"][0]), int(exp["image_size"][1]))
    inner = (int(exp["pattern_size_inner_corners"][0]), int(exp["pattern_size_inner_corners"][1]))
    cams = [
        CameraModel(
            model="fisheye",
            width=size[0],
            height=size[1],
            K=np.array(exp[f"K_{s}"]),
            dist=np.array(exp[f"D_{s}"]),
        )
        for s in ("left", "right")
    ]
    pairs = []
    for n in exp["pairs"]:
        pl = chessboard(d / f"left-{n}.png", inner)
        pr = chessboard(d / f"right-{n}.png", inner)
        if float(np.dot(pl[-1] - pl[0], pr[-1] - pr[0])) < 0:
            pr = pr[::-1].copy()
        pairs.append((_det(pl, size), _det(pr, size)))
    return StereoSet(
        name="ros_fisheye_stereo",
        left=cams[0],
        right=cams[1],
        pairs=pairs,
        spec=chessboard_spec(inner, 1.0),
    )


SETS = {
    "opencv_chessboard_stereo": opencv_chessboard_stereo,
    "bouguet_stereo_example5": bouguet_stereo_example5,
    "ros_fisheye_stereo": ros_fisheye_stereo,
}
