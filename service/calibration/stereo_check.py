"""The square-length check of a stereo pair: the board triangulated through ``T_left_right``.

Two questions about a ``T_left_right`` and a board spec, asked of synchronized pairs:

1. Do the cameras' rays meet? Each common corner is triangulated and reprojected into both
   images. Through the right pose the rays miss each other only by the corner noise: one
   redundant coordinate per corner leaves a reprojection rms of about half the single-camera
   PnP rms (2N - 6 redundant of 2N). ``ray_rms_px`` above ``MAX_RAY_TO_CORNER_NOISE`` times the
   PnP rms means the rotation, the baseline's direction or a lens model is wrong.
2. Is the board the right size? The distance between neighbouring triangulated corners,
   against the spec's square length. The triangulated scale follows the baseline's length, so
   this catches a wrong baseline, a board entered in millimetres and a misprinted board. The
   tolerance is the check's own uncertainty: ``n_sigma`` times the 1-sigma of the measured
   ratio, which combines the standard error of the mean over pairs (the larger of the
   triangulation noise propagated through each pair's scatter of edge lengths and the spread
   of the per-pair values) with the relative 1-sigma of the baseline when that is known.

Run on a stereo result solved from the same board, the size question checks self-consistency
only (a wrong square length scales the solved baseline with it); the rays question still
catches a solve that went wrong. Run on an imported or older ``T_left_right``, both apply.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from service.errors import BadInput
from service.geometry import invert
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, board_pose
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]

#: common corners a pair needs to enter the check
MIN_COMMON_CORNERS = 6
#: rays missing each other by more than this many times the PnP rms: the pose does not fit
MAX_RAY_TO_CORNER_NOISE = 3.0
#: the standard error of a median is about sqrt(pi / 2) that of a mean
_MEDIAN_EFFICIENCY = float(np.sqrt(np.pi / 2))


@dataclass(frozen=True, slots=True, kw_only=True)
class SquareCheck:
    """Triangulated square length against the board's, with its own uncertainty.

    measured_m: mean over pairs of each pair's median neighbour distance; sigma_ratio: 1-sigma
    of measured / expected; tolerance: ``n_sigma`` * sigma_ratio, the |ratio - 1| that passes.
    ray_rms_px: reprojection rms of the triangulated corners in both images; corner_noise_px:
    the rms of each camera's own PnP fits (independent of ``T_left_right``).
    """

    measured_m: float
    expected_m: float
    ratio: float
    sigma_ratio: float
    tolerance: float
    ray_rms_px: float
    corner_noise_px: float
    n_edges: int
    n_pairs: int

    @property
    def rays_meet(self) -> bool:
        return self.ray_rms_px <= MAX_RAY_TO_CORNER_NOISE * self.corner_noise_px

    @property
    def scale_agrees(self) -> bool:
        return abs(self.ratio - 1.0) <= self.tolerance

    @property
    def passed(self) -> bool:
        return self.rays_meet and self.scale_agrees

    @property
    def diagnosis(self) -> str:
        if not self.rays_meet:
            return (
                f"T_left_right does not fit these pairs: the cameras' rays miss each other by "
                f"{self.ray_rms_px:.2f} px rms where the corners are good to "
                f"{self.corner_noise_px:.2f} px (a wrong rotation or lens model)"
            )
        r = self.ratio
        if self.scale_agrees:
            return (
                f"square length agrees with the board ({100 * (r - 1):+.3f} %, "
                f"tolerance +-{100 * self.tolerance:.3f} %)"
            )
        if 500 < r < 2000 or 0.0005 < r < 0.002:
            return "off by ~1000x: a square length in millimetres where metres are expected"
        return (
            f"off by {100 * (r - 1):+.2f} % (tolerance +-{100 * self.tolerance:.3f} %): measure "
            "the printed square (print scale), or the baseline is wrong"
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "measured_m": self.measured_m,
            "expected_m": self.expected_m,
            "ratio": self.ratio,
            "sigma_ratio": self.sigma_ratio,
            "tolerance": self.tolerance,
            "ray_rms_px": self.ray_rms_px,
            "corner_noise_px": self.corner_noise_px,
            "passed": self.passed,
            "n_edges": self.n_edges,
            "n_pairs": self.n_pairs,
            "diagnosis": self.diagnosis,
        }


def common_corners(
    a: CharucoDetection, b: CharucoDetection
) -> tuple[NDArray[np.int32], Array, Array]:
    """Corner ids (K,) both detections hold, and their pixels (K, 2) in each."""
    ids, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    return ids.astype(np.int32), a.corners_px[ia], b.corners_px[ib]


def _edge_lengths(ids: NDArray[np.int32], X: Array, spec: CharucoSpec) -> Array:
    """Distances between row and column neighbours among the corners ``ids`` at ``X`` (N, 3)."""
    nx = spec.squares_x - 1
    pos = {int(i): k for k, i in enumerate(ids)}
    out: list[float] = []
    for i, k in pos.items():
        if (i % nx) != nx - 1 and (i + 1) in pos:
            out.append(float(np.linalg.norm(X[pos[i + 1]] - X[k])))
        if (i + nx) in pos:
            out.append(float(np.linalg.norm(X[pos[i + nx]] - X[k])))
    return np.asarray(out)


def _pnp_sq(det: CharucoDetection, spec: CharucoSpec, cam: CameraModel) -> tuple[float, int]:
    """Sum of squared PnP residuals (px^2) and the corner count, (0, 0) without a pose."""
    try:
        bp = board_pose(det, spec, cam)
    except ValueError:
        return 0.0, 0
    return bp.rms_px**2 * bp.n_corners, bp.n_corners


def square_length_check(
    left: CameraModel,
    right: CameraModel,
    T_left_right: Array,
    pairs: Sequence[tuple[CharucoDetection, CharucoDetection]],
    spec: CharucoSpec,
    *,
    sigma_baseline_m: float | None = None,
    n_sigma: float = 3.0,
) -> SquareCheck:
    """Triangulate the common corners of every pair: do the rays meet, is the board its size?

    ``sigma_baseline_m``: the 1-sigma of the baseline, when known, widens the size tolerance by
    its relative size. Raises BadInput when no pair shares enough corners.
    """
    T_lr = np.asarray(T_left_right, dtype=np.float64)
    T_rl = invert(T_lr)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = T_rl[:3, :]
    medians: list[float] = []
    sems: list[float] = []
    n_edges = 0
    ray_sq, ray_n = 0.0, 0
    pnp_sq, pnp_n = 0.0, 0
    for a, b in pairs:
        ids, pa, pb = common_corners(a, b)
        if ids.size < MIN_COMMON_CORNERS:
            continue
        na, nb = left.normalize(pa), right.normalize(pb)
        Xh = cv2.triangulatePoints(P1, P2, na.T.astype(np.float64), nb.T.astype(np.float64))
        X = (Xh[:3] / Xh[3]).T  # (K, 3) in the left camera
        ls = _edge_lengths(ids, X, spec)
        if ls.size < 2:
            continue
        medians.append(float(np.median(ls)))
        sems.append(_MEDIAN_EFFICIENCY * float(np.std(ls, ddof=1)) / np.sqrt(ls.size))
        n_edges += ls.size
        e = np.vstack([left.project(X) - pa, right.project(X @ T_rl[:3, :3].T + T_rl[:3, 3]) - pb])
        e[~np.isfinite(e)] = 1e3  # a corner triangulated behind a camera
        ray_sq += float(np.sum(e**2))
        ray_n += e.shape[0]
        for det, cam in ((a, left), (b, right)):
            s, n = _pnp_sq(det, spec, cam)
            pnp_sq, pnp_n = pnp_sq + s, pnp_n + n
    if not medians:
        raise BadInput("no pair shares enough corners to triangulate the board")
    L = spec.square_length_m
    m = np.asarray(medians)
    k = m.size
    measured = float(np.mean(m))
    sem_noise = float(np.sqrt(np.sum(np.square(sems)))) / k
    sem_spread = float(np.std(m, ddof=1) / np.sqrt(k)) if k > 1 else 0.0
    rel_b = 0.0
    if sigma_baseline_m is not None:
        rel_b = float(sigma_baseline_m) / max(float(np.linalg.norm(T_lr[:3, 3])), 1e-12)
    sigma_ratio = float(np.hypot(max(sem_noise, sem_spread) / L, rel_b))
    return SquareCheck(
        measured_m=measured,
        expected_m=L,
        ratio=measured / L,
        sigma_ratio=sigma_ratio,
        tolerance=n_sigma * sigma_ratio,
        ray_rms_px=float(np.sqrt(ray_sq / max(ray_n, 1))),
        corner_noise_px=float(np.sqrt(pnp_sq / pnp_n)) if pnp_n else float("nan"),
        n_edges=n_edges,
        n_pairs=k,
    )
