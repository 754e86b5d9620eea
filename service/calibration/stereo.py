"""Stereo extrinsics with fixed intrinsics, and the triangulated square-length check.

``T_left_right`` maps right-camera points into the left camera (OpenCV's stereoCalibrate R, T
map left points into the right camera, so T_right_left = [R | T]).

The square-length check triangulates the board's corners from both cameras and compares the
distance between neighbouring corners with the board's square length. Run on a stereo result
solved from the same board, it checks self-consistency only (a wrong square length scales the
baseline with it); run on an imported or older ``T_left_right`` it catches the millimetre/metre
and print-scale mistakes: a square triangulated 1000x or a few percent off the spec.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from service.errors import BadInput
from service.geometry import invert, make_T
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]

MIN_PAIRS = 3
MIN_COMMON_CORNERS = 6


@dataclass(frozen=True, slots=True, kw_only=True)
class SquareCheck:
    """Triangulated square length (median over neighbouring corners) against the board's."""

    measured_m: float
    expected_m: float
    ratio: float
    tolerance: float
    passed: bool
    n_edges: int

    @property
    def diagnosis(self) -> str:
        if self.passed:
            return "square length agrees with the board"
        r = self.ratio
        if 500 < r < 2000 or 0.0005 < r < 0.002:
            return "off by ~1000x: a square length in millimetres where metres are expected"
        return f"off by {100 * (r - 1):+.2f} %: measure the printed square (print scale)"

    def to_json(self) -> dict[str, Any]:
        return {
            "measured_m": self.measured_m,
            "expected_m": self.expected_m,
            "ratio": self.ratio,
            "tolerance": self.tolerance,
            "passed": self.passed,
            "n_edges": self.n_edges,
            "diagnosis": self.diagnosis,
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class StereoResult:
    T_left_right: Array = field(repr=False)
    rms_px: float
    n_pairs: int
    square: SquareCheck

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T_left_right[:3, 3]))

    def to_json(self) -> dict[str, Any]:
        return {
            "T_left_right": {"matrix": self.T_left_right.tolist()},
            "baseline_m": self.baseline_m,
            "rms_px": self.rms_px,
            "n_pairs": self.n_pairs,
            "square_length_check": self.square.to_json(),
        }


def _common(a: CharucoDetection, b: CharucoDetection) -> tuple[NDArray[np.int32], Array, Array]:
    ids, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    return ids.astype(np.int32), a.corners_px[ia], b.corners_px[ib]


def _pairs(
    pairs: Sequence[tuple[CharucoDetection, CharucoDetection]],
) -> list[tuple[NDArray[np.int32], Array, Array]]:
    out = [_common(a, b) for a, b in pairs]
    return [c for c in out if c[0].size >= MIN_COMMON_CORNERS]


def square_length_check(
    left: CameraModel,
    right: CameraModel,
    T_left_right: Array,
    pairs: Sequence[tuple[CharucoDetection, CharucoDetection]],
    spec: CharucoSpec,
    *,
    tolerance: float = 0.01,
) -> SquareCheck:
    """Triangulate the common corners of every pair; compare neighbour distances with the spec."""
    T_rl = invert(np.asarray(T_left_right, dtype=np.float64))
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = T_rl[:3, :]
    nx = spec.squares_x - 1
    lengths: list[float] = []
    for ids, pa, pb in _pairs(pairs):
        na = left.normalize(pa)
        nb = right.normalize(pb)
        X = cv2.triangulatePoints(P1, P2, na.T.astype(np.float64), nb.T.astype(np.float64))
        X = (X[:3] / X[3]).T  # (N, 3) in the left camera
        pos = {int(i): k for k, i in enumerate(ids)}
        for i, k in pos.items():
            # right neighbour (same row) and lower neighbour
            if (i % nx) != nx - 1 and (i + 1) in pos:
                lengths.append(float(np.linalg.norm(X[pos[i + 1]] - X[k])))
            if (i + nx) in pos:
                lengths.append(float(np.linalg.norm(X[pos[i + nx]] - X[k])))
    if not lengths:
        raise BadInput("no pair shares enough corners to triangulate the board")
    measured = float(np.median(lengths))
    ratio = measured / spec.square_length_m
    return SquareCheck(
        measured_m=measured,
        expected_m=spec.square_length_m,
        ratio=ratio,
        tolerance=tolerance,
        passed=abs(ratio - 1.0) <= tolerance,
        n_edges=len(lengths),
    )


def stereo_calibrate(
    left: CameraModel,
    right: CameraModel,
    pairs: Sequence[tuple[CharucoDetection, CharucoDetection]],
    spec: CharucoSpec,
    *,
    tolerance: float = 0.01,
) -> StereoResult:
    """``T_left_right`` from synchronized pairs, intrinsics fixed (both models must match kind).

    Raises BadInput with fewer than 3 pairs sharing at least 6 corners.
    """
    common = _pairs(pairs)
    if len(common) < MIN_PAIRS:
        raise BadInput(
            f"{len(common)} pairs show at least {MIN_COMMON_CORNERS} common corners; "
            f"stereo needs {MIN_PAIRS} or more"
        )
    if (left.model == "fisheye") != (right.model == "fisheye"):
        raise BadInput("stereo needs both cameras fisheye or both not fisheye")
    board = spec.corners_board()
    obj = [board[ids].reshape(-1, 1, 3) for ids, _, _ in common]
    ia = [pa.reshape(-1, 1, 2) for _, pa, _ in common]
    ib = [pb.reshape(-1, 1, 2) for _, _, pb in common]
    size = (left.width, left.height)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    if left.model == "fisheye":
        res_f: tuple[Any, ...] = cv2.fisheye.stereoCalibrate(
            obj,
            ia,
            ib,
            left.K,
            left.dist.reshape(1, 4),
            right.K,
            right.dist.reshape(1, 4),
            size,
            flags=cv2.fisheye.CALIB_FIX_INTRINSIC,
            criteria=crit,
        )
        rms, R, T = res_f[0], res_f[5], res_f[6]
    else:
        res: tuple[Any, ...] = cv2.stereoCalibrate(
            [o.astype(np.float32) for o in obj],
            [p.astype(np.float32) for p in ia],
            [p.astype(np.float32) for p in ib],
            left.K,
            left.dist,
            right.K,
            right.dist,
            size,
            flags=cv2.CALIB_FIX_INTRINSIC,
            criteria=crit,
        )
        rms, R, T = res[0], res[5], res[6]
    T_right_left = make_T(
        np.asarray(R, dtype=np.float64), np.asarray(T, dtype=np.float64).reshape(3)
    )
    T_lr = invert(T_right_left)
    return StereoResult(
        T_left_right=T_lr,
        rms_px=float(rms),
        n_pairs=len(common),
        square=square_length_check(left, right, T_lr, pairs, spec, tolerance=tolerance),
    )
