"""ChArUco intrinsics for the pinhole (5), rational (8) and fisheye (4) models.

The solve is OpenCV's (``calibrateCameraExtended``, ``fisheye.calibrate``); on top of it come
the things a user needs to trust the result: 1-sigma standard deviations of every parameter
(from the Jacobian of the final fit, scaled by the residual variance, the same estimate OpenCV
gives for pinhole and that we compute the same way for fisheye), per-view errors, rejection of
outlier views, a coverage grid of the image, and the verdict against 0.3 px (good) and 0.5 px
(suspect).

``rms_px`` follows OpenCV: sqrt(mean over corners of |residual|^2), a 2-D error. With iid
Gaussian corner noise of sigma px per axis it is about sigma * sqrt(2 * (1 - P / (2 N))) for
P parameters and N corners.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from service.calibration.model import PARENT_BASE, CameraCalibration
from service.errors import BadInput
from service.geometry import T_from_rvec_tvec
from service.vision.camera import DIST_LENGTH, CameraModel, ModelName
from service.vision.charuco import CharucoDetection, CharucoFrames, DroppedFrame, detect_frames
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]
Verdict = Literal["good", "fair", "suspect"]

PARAM_NAMES: dict[str, tuple[str, ...]] = {
    "pinhole": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
    "rational": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
    "fisheye": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
}

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


class NotEnoughViews(BadInput):
    """Too few usable views for the requested model (the message lists why frames were dropped)."""

    code = "not_enough_views"


@dataclass(frozen=True, slots=True, kw_only=True)
class IntrinsicsConfig:
    """Thresholds of the intrinsics solve.

    ``good_px`` / ``suspect_px``: verdict bounds on rms. ``outlier_factor`` and ``outlier_floor_px``:
    a view whose rms exceeds max(factor * median view rms, floor) is rejected, worst first, while
    at least ``min_views`` remain. ``grid``: (columns, rows) of the coverage grid.
    ``extrapolate_warn_px``: warn when the projection at an image corner has a larger 1-sigma.
    """

    good_px: float = 0.3
    suspect_px: float = 0.5
    outlier_factor: float = 3.0
    outlier_floor_px: float = 0.5
    min_views: int = 4
    grid: tuple[int, int] = (8, 6)
    min_corner_fraction: float = 0.5
    extrapolate_warn_px: float = 0.5

    def __post_init__(self) -> None:
        if not 0 < self.good_px <= self.suspect_px:
            raise ValueError("need 0 < good_px <= suspect_px")
        if self.min_views < 3:
            raise ValueError("min_views must be at least 3")
        if self.grid[0] < 1 or self.grid[1] < 1:
            raise ValueError("grid must have at least one cell")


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

    Per kept view i: names[i], per_view_rms_px[i], T_camera_board[i] (4, 4),
    corners_px[i] (N_i, 2), residuals_px[i] (N_i, 2) = projected - detected.
    std_devs: 1-sigma of each parameter of PARAM_NAMES[model] (px for fx..cy; 0 for one held
    fixed). model_selection (rational only): which coefficients were held at 0 and the F-test
    that decided it (``_fit_selected``).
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

    @property
    def n_corners(self) -> int:
        return int(sum(c.shape[0] for c in self.corners_px))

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
        }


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


def _project_with_jacobian(
    model: ModelName, obj: Array, rvec: Array, tvec: Array, K: Array, dist: Array
) -> tuple[Array, Array, Array]:
    """Projection (N, 2), d/d intrinsics (2N, P) in PARAM_NAMES order, d/d (rvec, tvec) (2N, 6)."""
    if model == "fisheye":
        px, J = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, dist.reshape(1, 4))
        Jf: Array = np.asarray(
            J, dtype=np.float64
        )  # (2N, 15): f(2), c(2), k(4), rvec(3), tvec(3), alpha
        return np.asarray(px, dtype=np.float64).reshape(-1, 2), Jf[:, :8], Jf[:, 8:14]
    px, J = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, dist)
    Jp: Array = np.asarray(
        J, dtype=np.float64
    )  # (2N, 10 + n): rvec(3), tvec(3), f(2), c(2), dist(n)
    n = len(PARAM_NAMES[model])
    return np.asarray(px, dtype=np.float64).reshape(-1, 2), Jp[:, 6 : 6 + n], Jp[:, :6]


@dataclass(frozen=True, slots=True)
class _Fit:
    K: Array
    dist: Array
    rvecs: list[Array]
    tvecs: list[Array]
    residuals: list[Array]  # (N_i, 2) per view
    std: Array  # (P,); 0 for a fixed coefficient
    cov: Array  # (P, P) of the intrinsics; 0 in a fixed coefficient's row and column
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
    K, dist, rvecs, tvecs = _solve(model, obj, img, size, fixed)
    n_int = len(PARAM_NAMES[model])
    M = len(obj)
    rows_J: list[Array] = []
    residuals: list[Array] = []
    for v in range(M):
        px, J_int, J_ext = _project_with_jacobian(model, obj[v], rvecs[v], tvecs[v], K, dist)
        residuals.append(px - img[v])
        block = np.zeros((J_int.shape[0], n_int + 6 * M))
        block[:, :n_int] = J_int
        block[:, n_int + 6 * v : n_int + 6 * v + 6] = J_ext
        rows_J.append(block)
    J = np.vstack(rows_J)
    free = np.array([n not in fixed for n in PARAM_NAMES[model]] + [True] * (6 * M))
    J = J[:, free]
    r = np.concatenate([e.reshape(-1) for e in residuals])
    dof = max(r.size - J.shape[1], 1)
    rss = float(r @ r)
    JtJ = J.T @ J
    free_int = np.flatnonzero(free[:n_int])
    cov = np.zeros((n_int, n_int))
    try:
        k = free_int.size
        cov[np.ix_(free_int, free_int)] = (np.linalg.inv(JtJ) * (rss / dof))[:k, :k]
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        cov = np.full((n_int, n_int), np.inf)
        std = np.full(n_int, np.inf)
    return _Fit(
        K=K,
        dist=dist,
        rvecs=rvecs,
        tvecs=tvecs,
        residuals=residuals,
        std=std,
        cov=cov,
        rss=rss,
        dof=dof,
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
    out = r_u * num / den
    return out


def _extrapolation(
    camera: CameraModel, fit: _Fit, corners: Sequence[Array], extrapolate_warn_px: float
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
    if np.all(np.isfinite(fit.cov)):
        rays = camera.normalize(img_corners)
        sig = 0.0
        for ray in rays:
            obj = np.array([[ray[0], ray[1], 1.0]])
            _, J, _ = _project_with_jacobian(
                model, obj, np.zeros(3), np.zeros(3), camera.K, camera.dist
            )
            sig = max(sig, float(np.sqrt(max(np.trace(J @ fit.cov @ J.T), 0.0))))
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
    per_view = np.array([np.sqrt(np.mean(np.sum(e**2, axis=1))) for e in fit.residuals])
    all_r = np.concatenate(fit.residuals)
    rms = float(np.sqrt(np.mean(np.sum(all_r**2, axis=1))))
    camera = CameraModel(model=model, width=size[0], height=size[1], K=fit.K, dist=fit.dist)
    Ts = tuple(T_from_rvec_tvec(r, t) for r, t in zip(fit.rvecs, fit.tvecs, strict=True))
    centre_b = spec.corners_board().mean(axis=0)
    distances = np.array([float(np.linalg.norm(T[:3, :3] @ centre_b + T[:3, 3])) for T in Ts])
    return IntrinsicsResult(
        camera=camera,
        rms_px=rms,
        std_devs={n: float(s) for n, s in zip(PARAM_NAMES[model], fit.std, strict=True)},
        names=tuple(view_names),
        per_view_rms_px=per_view,
        T_camera_board=Ts,
        corners_px=tuple(img),
        residuals_px=tuple(fit.residuals),
        rejected=tuple(rejected),
        coverage=_coverage(img, size, distances, cfg.grid),
        extrapolation=_extrapolation(camera, fit, img, cfg.extrapolate_warn_px),
        verdict=verdict_for(rms, cfg),
        config=cfg,
        model_selection=selection,
    )
