"""ChArUco intrinsics for the pinhole (5), rational (8) and fisheye (4) models.

OpenCV's solve (``calibrateCameraExtended``, ``fisheye.calibrate``) gives the start, rejects
outlier views and decides the rational model's held coefficients (F-test); Calwatch's own
refinement (``intrinsics_refine``) then leaves out outlier corners one by one, fits the board's
two-parameter warp when the data show one, and gives the 1-sigma of every parameter: formal
(Jacobian and the inliers' residual variance) raised to the leave-views-out spread where that
is larger than its own noise. On top come what a user needs to trust the result: per-view
errors, a coverage grid of the image, the extrapolation report, the projection uncertainty at
any pixel and the two halves' cross-validation (``intrinsics_uncertainty``), and the verdict
against 0.3 px (good) and 0.5 px (suspect).

``rms_px`` follows OpenCV: sqrt(mean over the inlier corners of |residual|^2), a 2-D error. With
iid Gaussian corner noise of sigma px per axis it is about sigma * sqrt(2 * (1 - P / (2 N))) for
P parameters and N corners.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from service.calibration.intrinsics_projection import (
    PARAM_NAMES as PARAM_NAMES,  # re-exported: the public name of the parameter order
)
from service.calibration.intrinsics_projection import (
    project_only,
    project_with_jacobian,
)
from service.calibration.intrinsics_refine import (
    Decisions,
    Refined,
    combined_covariance,
    refine,
    refine_decided,
    warp_p_value,
    with_leave_out,
)
from service.calibration.intrinsics_uncertainty import (
    CV_RATIO_WARN,
    CrossValidation,
    cross_validation,
    projection_sigma_px,
)
from service.calibration.model import PARENT_BASE, CameraCalibration
from service.errors import BadInput
from service.geometry import T_from_rvec_tvec
from service.vision.camera import DIST_LENGTH, CameraModel, ModelName
from service.vision.charuco import CharucoDetection, CharucoFrames, DroppedFrame, detect_frames
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]
Verdict = Literal["good", "fair", "suspect"]


_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


class NotEnoughViews(BadInput):
    """Too few usable views for the requested model (the message lists why frames were dropped)."""

    code = "not_enough_views"


class InitialSolveFailed(NotEnoughViews):
    """OpenCV's solve that starts the refinement failed (``cv2.fisheye.calibrate`` cannot
    estimate its initial board poses from views this few or this oblique)."""


def _cv2_message(e: Exception) -> str:
    """The one-line reason of a cv2.error (its ``err`` text, else the whole message)."""
    err = getattr(e, "err", None)
    text = str(err) if err else str(e)
    return " ".join(text.split())[:200]


@dataclass(frozen=True, slots=True, kw_only=True)
class IntrinsicsConfig:
    """Thresholds of the intrinsics solve.

    ``good_px`` / ``suspect_px``: verdict bounds on rms. ``outlier_factor`` and ``outlier_floor_px``:
    a view whose rms exceeds max(factor * median view rms, floor) is rejected, worst first, while
    at least ``min_views`` remain. ``grid``: (columns, rows) of the coverage grid.
    ``extrapolate_warn_px``: warn when the projection at an image corner has a larger 1-sigma.
    ``corner_outlier_k``: after OpenCV's solve, the refinement leaves out each corner whose
    residual exceeds this many robust sigmas (0: keep every corner). ``fit_board_warp``: the
    refinement fits the board's two-parameter warp (``intrinsics_refine``). ``leave_out``: the
    reported 1-sigma also covers the leave-views-out spread. ``cross_validate``: solve the two
    halves of the views too and compare them (needs 2 x ``min_views`` views).
    """

    good_px: float = 0.3
    suspect_px: float = 0.5
    outlier_factor: float = 3.0
    outlier_floor_px: float = 0.5
    min_views: int = 4
    grid: tuple[int, int] = (8, 6)
    min_corner_fraction: float = 0.5
    extrapolate_warn_px: float = 0.5
    corner_outlier_k: float = 4.0
    fit_board_warp: bool = True
    leave_out: bool = True
    cross_validate: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.good_px <= self.suspect_px:
            raise ValueError("need 0 < good_px <= suspect_px")
        if self.min_views < 3:
            raise ValueError("min_views must be at least 3")
        if self.grid[0] < 1 or self.grid[1] < 1:
            raise ValueError("grid must have at least one cell")
        if self.corner_outlier_k != 0 and self.corner_outlier_k < 2.5:
            raise ValueError("corner_outlier_k must be 0 (off) or at least 2.5 sigmas")


@dataclass(frozen=True, slots=True, kw_only=True)
class Coverage:
    """Which cells of a (rows, cols) grid over the image saw corners, and at what distances.

    counts: (rows, cols) int corners per cell over all kept views. ``centre_covered``: the
    central cells saw corners. distances_m: (M,) board-centre distance per view.
    """

    counts: NDArray[np.int64] = field(repr=False)
    fraction: float
    centre_covered: bool
    distances_m: Array = field(repr=False)

    def to_json(self) -> dict[str, Any]:
        d = self.distances_m
        return {
            "grid_rows": int(self.counts.shape[0]),
            "grid_cols": int(self.counts.shape[1]),
            "counts": self.counts.tolist(),
            "fraction": self.fraction,
            "centre_covered": self.centre_covered,
            "distance_min_m": float(d.min()) if d.size else None,
            "distance_max_m": float(d.max()) if d.size else None,
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class Extrapolation:
    """How far out the data pin the lens, and how the fitted distortion behaves beyond.

    ``data_radius_px``: the largest distance of a kept corner from the principal point;
    ``corner_radius_px``: that of the farthest image corner; ``fraction`` their ratio (below 1
    the model is extrapolated into the rim). ``monotonic``: the fitted radial distortion maps
    undistorted radius to image radius one-to-one (strictly increasing) from the centre out to
    the farthest image corner (False when it folds back or never reaches the corner).
    ``corner_sigma_px``: the largest 1-sigma (2-D) over the four image corners of the
    projection of the fitted camera's ray through that corner, from the parameters' covariance
    (a large value: the data do not pin the lens there). ``warnings``: plain-language findings.
    """

    data_radius_px: float
    corner_radius_px: float
    fraction: float
    monotonic: bool
    corner_sigma_px: float
    warnings: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "data_radius_px": self.data_radius_px,
            "corner_radius_px": self.corner_radius_px,
            "fraction": self.fraction,
            "monotonic_to_corner": self.monotonic,
            "corner_sigma_px": self.corner_sigma_px,
            "warnings": list(self.warnings),
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class IntrinsicsResult:
    """The calibrated camera and everything needed to judge it.

    Per kept view i: names[i], per_view_rms_px[i] (its inlier corners), T_camera_board[i]
    (4, 4), corners_px[i] (N_i, 2), residuals_px[i] (N_i, 2) = projected - detected (outliers
    included), outlier_corners[i] (N_i,) bool: the corners the refinement left out.
    ``rms_px``: over the inlier corners.
    std_devs: 1-sigma of each parameter of PARAM_NAMES[model] (px for fx..cy; 0 for one held
    fixed): the formal one (``std_devs_formal``: the Jacobian and the inliers' residual
    variance), raised to the leave-views-out spread (``std_devs_leave_out``; None with fewer
    than 3 views) where that is larger than its own scatter explains
    (``intrinsics_refine.combined_covariance``). covariance: (P, P) of the intrinsics, the one std_devs come from (what
    ``projection_sigma_px`` uses). board_warp: the board's warp (w_x, w_y) as fitted
    (``fitted_mm``: the deflection of its centre lines, ``intrinsics_refine``), its 1-sigma
    (``sigma_mm``), the Wald test's ``p_value`` against a flat board and whether the solve
    kept it (``used``; when not, the board is held flat).
    model_selection (rational only): which coefficients were held at 0 and the F-test
    that decided it (``_fit_selected``). cross_validation: the two halves' comparison (None,
    with ``cross_validation_note`` saying why, when there are too few views or it is off).
    """

    camera: CameraModel
    rms_px: float
    std_devs: dict[str, float]
    names: tuple[str, ...]
    per_view_rms_px: Array = field(repr=False)
    T_camera_board: tuple[Array, ...] = field(repr=False)
    corners_px: tuple[Array, ...] = field(repr=False)
    residuals_px: tuple[Array, ...] = field(repr=False)
    rejected: tuple[DroppedFrame, ...]
    coverage: Coverage
    extrapolation: Extrapolation
    verdict: Verdict
    config: IntrinsicsConfig
    model_selection: dict[str, Any] | None = None
    outlier_corners: tuple[NDArray[np.bool_], ...] = field(default=(), repr=False)
    std_devs_formal: dict[str, float] = field(default_factory=dict)
    std_devs_leave_out: dict[str, float] | None = None
    covariance: Array = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    board_warp: dict[str, Any] = field(default_factory=dict)
    cross_validation: CrossValidation | None = None
    cross_validation_note: str = ""

    @property
    def n_corners(self) -> int:
        return int(sum(c.shape[0] for c in self.corners_px))

    @property
    def n_outlier_corners(self) -> int:
        return int(sum(int(m.sum()) for m in self.outlier_corners))

    @property
    def warnings(self) -> tuple[str, ...]:
        """Every finding the user should read beside the verdict."""
        out = list(self.extrapolation.warnings)
        cv = self.cross_validation
        if cv is not None and cv.ratio > CV_RATIO_WARN:
            out.append(
                f"cross-validation: {cv.verdict} (rms {cv.rms_px:.3g} px, predicted "
                f"{cv.predicted_rms_px:.3g} px)"
            )
        return tuple(out)

    def projection_sigma_px(self, px: NDArray[np.float64]) -> Array:
        """(N,) 1-sigma (worst direction, px) of the projection at pixels ``px`` (N, 2), the
        best-aligning rotation removed (``intrinsics_uncertainty``)."""
        return projection_sigma_px(self.camera, self.covariance, px)

    def to_calibration(
        self, camera_id: str, *, serial: str = "", parent: str = PARENT_BASE
    ) -> CameraCalibration:
        """A camera calibration (pose identity until an extrinsic calibration sets it)."""
        return CameraCalibration(
            camera_id=camera_id,
            serial=serial,
            intrinsics=self.camera,
            parent=parent,
            T_parent_camera=np.eye(4),
            rms_px=self.rms_px,
        )

    def to_json(self) -> dict[str, Any]:
        m = self.camera
        return {
            "model": m.model,
            "width": m.width,
            "height": m.height,
            "K": m.K.tolist(),
            "dist": m.dist.tolist(),
            "rms_px": self.rms_px,
            "verdict": self.verdict,
            "thresholds": {"good_px": self.config.good_px, "suspect_px": self.config.suspect_px},
            "std_devs": dict(self.std_devs),
            "n_views": len(self.names),
            "n_corners": self.n_corners,
            "per_view": [
                {
                    "name": n,
                    "rms_px": float(e),
                    "n_corners": int(c.shape[0]),
                    "distance_m": float(np.linalg.norm(T[:3, 3])),
                }
                for n, e, c, T in zip(
                    self.names,
                    self.per_view_rms_px,
                    self.corners_px,
                    self.T_camera_board,
                    strict=True,
                )
            ],
            "rejected": [
                {"name": r.name, "index": r.index, "reason": r.reason} for r in self.rejected
            ],
            "coverage": self.coverage.to_json(),
            "extrapolation": self.extrapolation.to_json(),
            **({"model_selection": self.model_selection} if self.model_selection else {}),
            "std_devs_formal": dict(self.std_devs_formal),
            "std_devs_leave_out": (
                dict(self.std_devs_leave_out) if self.std_devs_leave_out is not None else None
            ),
            "outlier_corners": self.n_outlier_corners,
            "board_warp": dict(self.board_warp),
            "projection_sigma_px": self._projection_summary(),
            "cross_validation": (
                self.cross_validation.to_json()
                if self.cross_validation is not None
                else {"skipped": self.cross_validation_note}
            ),
            "warnings": list(self.warnings),
        }

    def _projection_summary(self) -> dict[str, float]:
        m = self.camera
        if self.covariance.size == 0:
            return {}
        corners = np.array(
            [
                [0.0, 0.0],
                [m.width - 1.0, 0.0],
                [0.0, m.height - 1.0],
                [m.width - 1.0, m.height - 1.0],
            ]
        )
        s = self.projection_sigma_px(np.vstack([[[m.cx, m.cy]], corners]))
        return {"centre": float(s[0]), "image_corners_max": float(np.max(s[1:]))}


def verdict_for(rms_px: float, config: IntrinsicsConfig) -> Verdict:
    """good below ``good_px``, suspect above ``suspect_px``, fair between."""
    if rms_px < config.good_px:
        return "good"
    if rms_px > config.suspect_px:
        return "suspect"
    return "fair"


def _solve(
    model: ModelName,
    obj: list[Array],
    img: list[Array],
    size: tuple[int, int],
    fixed: tuple[str, ...] = (),
) -> tuple[Array, Array, list[Array], list[Array]]:
    """One OpenCV solve: K (3, 3), dist (n,), rvecs and tvecs (3,) per view; ``fixed``: the
    rational model's ``k3`` / ``k6`` held at 0."""
    if model == "fisheye":
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        o = [p.reshape(1, -1, 3) for p in obj]
        i = [p.reshape(1, -1, 2) for p in img]
        _, K, D, rv, tv = cv2.fisheye.calibrate(
            o, i, size, np.eye(3), np.zeros(4), flags=flags, criteria=_CRITERIA
        )
    else:
        flags = cv2.CALIB_RATIONAL_MODEL if model == "rational" else 0
        flags |= (cv2.CALIB_FIX_K3 if "k3" in fixed else 0) | (
            cv2.CALIB_FIX_K6 if "k6" in fixed else 0
        )
        o = [p.reshape(-1, 1, 3).astype(np.float32) for p in obj]
        i = [p.reshape(-1, 1, 2).astype(np.float32) for p in img]
        res = cv2.calibrateCameraExtended(
            o,
            i,
            size,
            None,
            None,
            flags=flags,
            criteria=_CRITERIA,  # type: ignore[call-overload]
        )
        K, D, rv, tv = res[1], res[2], res[3], res[4]
    dist = np.asarray(D, dtype=np.float64).reshape(-1)[: DIST_LENGTH[model]]
    return (
        np.asarray(K, dtype=np.float64),
        dist,
        [np.asarray(r, dtype=np.float64).reshape(3) for r in rv],
        [np.asarray(t, dtype=np.float64).reshape(3) for t in tv],
    )


@dataclass(frozen=True, slots=True)
class _Fit:
    """OpenCV's solve: the start of the refinement and what the F-test compares."""

    K: Array
    dist: Array
    rvecs: list[Array]
    tvecs: list[Array]
    residuals: list[Array]  # (N_i, 2) per view
    rss: float  # sum of squared residuals
    dof: int  # residuals minus free parameters
    fixed: tuple[str, ...] = ()


def _fit(
    model: ModelName,
    obj: list[Array],
    img: list[Array],
    size: tuple[int, int],
    fixed: tuple[str, ...] = (),
) -> _Fit:
    try:
        K, dist, rvecs, tvecs = _solve(model, obj, img, size, fixed)
    except cv2.error as e:
        raise InitialSolveFailed(
            f"OpenCV's initial {model} solve failed on {len(obj)} views "
            f"({_cv2_message(e)}): the views are too few or too oblique for its initial "
            "estimate; add views that show the board more squarely and fill more of the image"
        ) from e
    residuals = [
        project_only(model, o, r, t, K, dist) - i
        for o, i, r, t in zip(obj, img, rvecs, tvecs, strict=True)
    ]
    r = np.concatenate([e.reshape(-1) for e in residuals])
    n_free = len(PARAM_NAMES[model]) - len(fixed) + 6 * len(obj)
    return _Fit(
        K=K,
        dist=dist,
        rvecs=rvecs,
        tvecs=tvecs,
        residuals=residuals,
        rss=float(r @ r),
        dof=max(r.size - n_free, 1),
        fixed=fixed,
    )


#: The rational model's highest-order terms (r^6 of its numerator and denominator), held at 0
#: unless the data need them: with all 8 coefficients the ratio is nearly degenerate, fits the
#: data no better and swings by pixels beyond the radius the corners reach (measured on 20-view
#: captures: 0.07-12 px rms over the full image, against 0.02-0.06 px with these fixed).
RATIONAL_OPTIONAL = ("k3", "k6")
#: significance of the F-test that frees them: the data must reject the simpler lens this surely
RATIONAL_F_ALPHA = 1e-3


def _fit_selected(
    model: ModelName, obj: list[Array], img: list[Array], size: tuple[int, int]
) -> tuple[_Fit, dict[str, Any] | None]:
    """The fit, and for the rational model which of its coefficients the data support.

    Both the full rational lens and the one with ``RATIONAL_OPTIONAL`` at 0 are fitted; the
    full one is kept only when an F-test on their residuals rejects the simpler one at
    ``RATIONAL_F_ALPHA`` (the extra terms explain more than noise would).
    """
    if model != "rational":
        return _fit(model, obj, img, size), None
    from scipy.stats import f as f_dist

    full = _fit(model, obj, img, size)
    reduced = _fit(model, obj, img, size, RATIONAL_OPTIONAL)
    q = len(RATIONAL_OPTIONAL)
    F = max(reduced.rss - full.rss, 0.0) / q / max(full.rss / full.dof, 1e-300)
    p = float(f_dist.sf(F, q, full.dof))
    keep_full = p < RATIONAL_F_ALPHA
    chosen = full if keep_full else reduced
    selection = {
        "fixed_at_zero": list(chosen.fixed),
        "f_statistic": F,
        "p_value": p,
        "rms_full_px": _rms(full),
        "rms_reduced_px": _rms(reduced),
    }
    return chosen, selection


def _rms(fit: _Fit) -> float:
    all_r = np.concatenate(fit.residuals)
    return float(np.sqrt(np.mean(np.sum(all_r**2, axis=1))))


def _radial(model: ModelName, dist: Array, r_u: Array) -> Array:
    """Image (distorted) normalised radius of undistorted normalised radius ``r_u`` (radial
    terms only)."""
    if model == "fisheye":
        th = np.arctan(r_u)
        t2 = th**2
        k1, k2, k3, k4 = dist[:4]
        out: Array = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        return out
    s = r_u**2
    num = 1 + s * (dist[0] + s * (dist[1] + s * dist[4]))
    den = 1 + s * (dist[5] + s * (dist[6] + s * dist[7])) if model == "rational" else 1.0
    return np.asarray(r_u * num / den, dtype=np.float64)


def _extrapolation(
    camera: CameraModel, cov: Array, corners: Sequence[Array], extrapolate_warn_px: float
) -> Extrapolation:
    model = camera.model
    c = np.array([camera.cx, camera.cy])
    f = np.array([camera.fx, camera.fy])
    w, h = camera.width, camera.height
    img_corners = np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]])
    corner_radius = float(np.max(np.linalg.norm(img_corners - c, axis=1)))
    data_radius = max(float(np.max(np.linalg.norm(p - c, axis=1))) for p in corners)
    # monotonic out to the farthest corner, in normalised image radius
    rd_corner = float(np.max(np.linalg.norm((img_corners - c) / f, axis=1)))
    r_max = 20.0 if model != "fisheye" else 1e3  # fisheye: theta up to ~90 degrees
    r_u = np.concatenate([np.linspace(0.0, 2.0, 4001)[:-1], np.geomspace(2.0, r_max, 2000)])
    r_d = _radial(model, camera.dist, r_u)
    reach = np.flatnonzero(r_d >= rd_corner)
    monotonic = bool(reach.size) and bool(np.all(np.diff(r_d[: reach[0] + 1]) > 0))
    # 1-sigma of the projection of the fitted ray through each image corner
    sig = np.inf
    if np.all(np.isfinite(cov)):
        rays = camera.normalize(img_corners)
        sig = 0.0
        for ray in rays:
            obj = np.array([[ray[0], ray[1], 1.0]])
            _, J, _ = project_with_jacobian(
                model, obj, np.zeros(3), np.zeros(3), camera.K, camera.dist
            )
            sig = max(sig, float(np.sqrt(max(np.trace(J @ cov @ J.T), 0.0))))
    warnings: list[str] = []
    if not monotonic:
        warnings.append(
            "the fitted distortion is not one-to-one out to the image corners: "
            "undistorting the rim is unreliable"
        )
    if sig > extrapolate_warn_px:
        warnings.append(
            f"the corners of the image are extrapolated: the data reach {data_radius:.0f} of "
            f"{corner_radius:.0f} px from the principal point and the projection there is "
            f"uncertain by {sig:.2g} px (1-sigma); add views with the board in the image "
            "corners or use a model with fewer coefficients"
        )
    return Extrapolation(
        data_radius_px=data_radius,
        corner_radius_px=corner_radius,
        fraction=data_radius / corner_radius,
        monotonic=monotonic,
        corner_sigma_px=sig,
        warnings=tuple(warnings),
    )


def coverage_counts(
    corners: Sequence[Array], size: tuple[int, int], grid: tuple[int, int]
) -> NDArray[np.int64]:
    """(rows, cols) corners per cell of a ``grid`` = (cols, rows) over an image of ``size``."""
    cols, rows = grid
    w, h = size
    counts = np.zeros((rows, cols), dtype=np.int64)
    for c in corners:
        ci = np.clip(((c[:, 0] + 0.5) / w * cols).astype(int), 0, cols - 1)
        ri = np.clip(((c[:, 1] + 0.5) / h * rows).astype(int), 0, rows - 1)
        np.add.at(counts, (ri, ci), 1)
    return counts


def _coverage(
    corners: Sequence[Array], size: tuple[int, int], distances_m: Array, grid: tuple[int, int]
) -> Coverage:
    cols, rows = grid
    counts = coverage_counts(corners, size, grid)
    r0, r1 = (rows - 1) // 2, rows // 2
    c0, c1 = (cols - 1) // 2, cols // 2
    centre = counts[r0 : r1 + 1, c0 : c1 + 1]
    return Coverage(
        counts=counts,
        fraction=float(np.mean(counts > 0)),
        centre_covered=bool(np.all(centre > 0)),
        distances_m=distances_m,
    )


def _min_corners(model: ModelName) -> int:
    return len(PARAM_NAMES[model])


def calibrate_intrinsics(
    frames: CharucoFrames | Sequence[NDArray[np.generic]],
    spec: CharucoSpec,
    model: ModelName = "pinhole",
    *,
    names: Sequence[str] | None = None,
    config: IntrinsicsConfig | None = None,
) -> IntrinsicsResult:
    """Calibrate one camera from ChArUco images (or their detections).

    Raises NotEnoughViews (BadInput) when fewer than ``config.min_views`` frames show at least
    half the board, listing why each frame was dropped.
    """
    cfg = config or IntrinsicsConfig()
    if model not in PARAM_NAMES:
        raise BadInput(f"model must be one of {sorted(PARAM_NAMES)}, got {model!r}")
    if not isinstance(frames, CharucoFrames):
        frames = detect_frames(frames, spec, names=names, min_fraction=cfg.min_corner_fraction)
    rejected = list(frames.dropped)
    dets: list[CharucoDetection] = list(frames.detections)
    view_names = list(frames.names)
    view_index = list(frames.indices)
    if len(dets) < cfg.min_views or frames.image_size is None:
        why = "; ".join(f"{d.name}: {d.reason}" for d in frames.dropped[:5])
        more = f" (and {len(frames.dropped) - 5} more)" if len(frames.dropped) > 5 else ""
        raise NotEnoughViews(
            f"{len(dets)} usable views of the board, need at least {cfg.min_views}"
            + (f"; dropped: {why}{more}" if why else "")
            + (
                ". If no frame shows the board, the board spec (squares, dictionary) "
                "probably does not match the images"
                if not dets
                else ""
            )
        )
    size = frames.image_size
    obj = [d.object_points(spec) for d in dets]
    img = [d.corners_px for d in dets]
    fit, selection = _fit_selected(model, obj, img, size)
    while len(dets) > cfg.min_views:
        per_view = np.array([np.sqrt(np.mean(np.sum(e**2, axis=1))) for e in fit.residuals])
        med = float(np.median(per_view))
        limit = max(cfg.outlier_factor * med, cfg.outlier_floor_px)
        worst = int(np.argmax(per_view))
        if per_view[worst] <= limit:
            break
        rejected.append(
            DroppedFrame(
                index=view_index[worst],
                name=view_names[worst],
                reason=(
                    f"outlier view: rms {per_view[worst]:.3f} px exceeds "
                    f"max({cfg.outlier_factor:g} x median {med:.3f}, {cfg.outlier_floor_px:g}) px"
                ),
            )
        )
        for seq in (dets, view_names, view_index, obj, img):
            del seq[worst]  # type: ignore[attr-defined]
        fit, selection = _fit_selected(model, obj, img, size)
    names_p = PARAM_NAMES[model]
    ref, cov, warp_test = _refined(model, spec, obj, img, fit, cfg)
    P = len(names_p)
    K, dist = _K_dist_of(ref.theta)
    camera = CameraModel(model=model, width=size[0], height=size[1], K=K, dist=dist)
    inl = ref.inliers
    per_view = np.array(
        [
            np.sqrt(np.mean(np.sum(e[m] ** 2, axis=1)))
            for e, m in zip(ref.residuals, inl, strict=True)
        ]
    )
    all_r = np.concatenate([e[m] for e, m in zip(ref.residuals, inl, strict=True)])
    rms = float(np.sqrt(np.mean(np.sum(all_r**2, axis=1))))
    Ts = tuple(T_from_rvec_tvec(r, t) for r, t in zip(ref.rvecs, ref.tvecs, strict=True))
    centre_b = spec.corners_board().mean(axis=0)
    distances = np.array([float(np.linalg.norm(T[:3, :3] @ centre_b + T[:3, 3])) for T in Ts])
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    std_f = np.sqrt(np.clip(np.diag(ref.cov_formal), 0.0, None))
    std_lo = (
        np.sqrt(np.clip(np.diag(ref.cov_leave_out), 0.0, None))
        if ref.cov_leave_out is not None
        else None
    )
    cv, cv_note = _cross_validate(model, spec, obj, img, size, fit, cfg, bool(warp_test["used"]))
    return IntrinsicsResult(
        camera=camera,
        rms_px=rms,
        std_devs={n: float(x) for n, x in zip(names_p, std[:P], strict=True)},
        names=tuple(view_names),
        per_view_rms_px=per_view,
        T_camera_board=Ts,
        corners_px=tuple(img),
        residuals_px=tuple(ref.residuals),
        rejected=tuple(rejected),
        coverage=_coverage(img, size, distances, cfg.grid),
        extrapolation=_extrapolation(camera, cov[:P, :P], img, cfg.extrapolate_warn_px),
        verdict=verdict_for(rms, cfg),
        config=cfg,
        model_selection=selection,
        outlier_corners=tuple(~m for m in inl),
        std_devs_formal={n: float(x) for n, x in zip(names_p, std_f[:P], strict=True)},
        std_devs_leave_out=(
            {n: float(x) for n, x in zip(names_p, std_lo[:P], strict=True)}
            if std_lo is not None
            else None
        ),
        covariance=cov[:P, :P],
        board_warp=warp_test,
        cross_validation=cv,
        cross_validation_note=cv_note,
    )


def _K_dist_of(theta: Array) -> tuple[Array, Array]:
    K = np.array([[theta[0], 0.0, theta[2]], [0.0, theta[1], theta[3]], [0.0, 0.0, 1.0]])
    return K, np.asarray(theta[4:], dtype=np.float64)


def _board_extent(spec: CharucoSpec) -> tuple[float, float, float, float]:
    c = spec.corners_board()
    return float(c[:, 0].min()), float(c[:, 0].max()), float(c[:, 1].min()), float(c[:, 1].max())


#: significance of the test that keeps the board-warp term: the data must reject a flat board
#: this surely (on a flat board the two extra parameters only add variance: measured on renders)
WARP_ALPHA = 1e-3


def _refined(
    model: ModelName,
    spec: CharucoSpec,
    obj: Sequence[Array],
    img: Sequence[Array],
    fit: _Fit,
    cfg: IntrinsicsConfig,
) -> tuple[Refined, Array, dict[str, Any]]:
    """OpenCV's ``fit`` refined (``intrinsics_refine``), the covariance to report ((P + 2,
    P + 2) over the intrinsics and the board warp), and the warp test.

    The warp is fitted, then kept only when a Wald test (its fitted value against its formal
    covariance, chi-square with 2 degrees of freedom) rejects a flat board at ``WARP_ALPHA``;
    otherwise the solve is redone with the board flat. The leave-views-out solves redo both
    decisions (the per-corner rejection and the warp test) on each subset.
    """
    extent = _board_extent(spec)
    decisions = Decisions(
        param_names=PARAM_NAMES[model],
        fixed=fit.fixed,
        outlier_k=cfg.corner_outlier_k,
        fit_board_warp=cfg.fit_board_warp,
        warp_alpha=WARP_ALPHA,
    )
    ref, warped = refine_decided(
        model, obj, img, extent, fit.K, fit.dist, fit.rvecs, fit.tvecs, decisions
    )
    if cfg.leave_out:
        ref = with_leave_out(model, obj, img, extent, ref, decisions=decisions)
    test: dict[str, Any] = {"fitted_mm": [0.0, 0.0], "sigma_mm": [0.0, 0.0], "p_value": None}
    if warped is not None:
        P = len(PARAM_NAMES[model])
        # the warp's sigma: from the kept solve (leave-out included) when it is the warped one
        src = ref if ref.fit_warp else warped
        cov_w = combined_covariance(src.cov_formal, src.cov_leave_out, src.n_groups)
        sw = np.sqrt(np.clip(np.diag(cov_w[P:, P:]), 0.0, None))
        w = warped.warp_m
        test = {
            "fitted_mm": [1e3 * float(w[0]), 1e3 * float(w[1])],
            "sigma_mm": [1e3 * float(sw[0]), 1e3 * float(sw[1])],
            "p_value": warp_p_value(warped),
        }
    cov = combined_covariance(ref.cov_formal, ref.cov_leave_out, ref.n_groups)
    test["used"] = ref.fit_warp
    return ref, cov, test


def _cross_validate(
    model: ModelName,
    spec: CharucoSpec,
    obj: Sequence[Array],
    img: Sequence[Array],
    size: tuple[int, int],
    fit: _Fit,
    cfg: IntrinsicsConfig,
    warp: bool,
) -> tuple[CrossValidation | None, str]:
    """The even and the odd views solved apart (same held coefficients, the board warp fitted
    or held flat as in the whole solve) and compared, against their formal uncertainty."""
    if not cfg.cross_validate:
        return None, "cross-validation is off"
    M = len(obj)
    n_needed = 2 * cfg.min_views
    if n_needed > M:
        return None, (
            f"{M} views: cross-validation needs at least {n_needed} (two halves of {cfg.min_views})"
        )
    P = len(PARAM_NAMES[model])
    halves = []
    for h in (0, 1):
        o, i = list(obj[h::2]), list(img[h::2])
        try:
            K0, d0, rv, tv = _solve(model, o, i, size, fit.fixed)
        except cv2.error as e:
            return None, f"a half-solve failed: {e}"
        ref = refine(
            model,
            o,
            i,
            _board_extent(spec),
            K0,
            d0,
            rv,
            tv,
            fixed=fit.fixed,
            param_names=PARAM_NAMES[model],
            fit_warp=warp,
            outlier_k=cfg.corner_outlier_k,
            leave_out=False,
        )
        K, dist = _K_dist_of(ref.theta)
        cam = CameraModel(model=model, width=size[0], height=size[1], K=K, dist=dist)
        halves.append((cam, ref.cov_formal[:P, :P], len(o)))
    (a, ca, na), (b, cb, nb) = halves
    return cross_validation(a, ca, na, b, cb, nb), ""
