"""What an intrinsics solve knows at each pixel: projection uncertainty and projection differences,
both with the best-aligning rotation removed (as mrcal's projection_uncertainty and
show-projection-diff report them).

A change of intrinsics that a small rotation of the camera undoes is not an error: the board
poses (and later the extrinsics) absorb it. So for a pixel q with ray v through the fitted lens,
the change of q for a change d theta of the intrinsics is taken after the rotation w that best
cancels it over an alignment grid covering the whole image:
dq = (J_theta(q) + J_w(q) Omega) d theta, Omega = -(J_w,grid^T J_w,grid)^-1 J_w,grid^T J_theta,grid.
Its covariance at q is L C L^T for the intrinsics covariance C; the figure given is the 1-sigma
in the worst direction (sqrt of the larger eigenvalue of that 2x2), in px.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.calibration.intrinsics_projection import project_with_jacobian
from service.vision.camera import CameraModel

Array = NDArray[np.float64]

#: alignment and summary grid: this many columns and rows of pixels over the whole image
GRID = (33, 19)


def image_grid(width: int, height: int, shape: tuple[int, int] = GRID) -> Array:
    """(cols * rows, 2) pixels evenly over the image, border pixels included."""
    us = np.linspace(0.0, width - 1.0, shape[0])
    vs = np.linspace(0.0, height - 1.0, shape[1])
    uu, vv = np.meshgrid(us, vs)
    return np.column_stack([uu.ravel(), vv.ravel()])


def _rays(camera: CameraModel, px: Array) -> Array:
    """(N, 3) rays (x/z, y/z, 1) through ``px`` (N, 2)."""
    return np.column_stack([camera.normalize(px), np.ones(len(px))])


def _jacobians(camera: CameraModel, px: Array) -> tuple[Array, Array]:
    """d q / d theta (2N, P) and d q / d w (2N, 3) at pixels px (N, 2)."""

    _, J_int, J_ext = project_with_jacobian(
        camera.model, _rays(camera, px), np.zeros(3), np.zeros(3), camera.K, camera.dist
    )
    return J_int, J_ext[:, :3]


def aligned_sensitivity(camera: CameraModel, px: ArrayLike) -> Array:
    """(N, 2, P): d q / d theta at pixels ``px`` (N, 2) after the best-aligning rotation."""
    q = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    Jg, Wg = _jacobians(camera, image_grid(camera.width, camera.height))
    Omega = -np.linalg.lstsq(Wg, Jg, rcond=None)[0]  # (3, P)
    Jq, Wq = _jacobians(camera, q)
    L = Jq + Wq @ Omega
    return np.asarray(L.reshape(len(q), 2, -1))


def projection_covariance(camera: CameraModel, cov: Array, px: ArrayLike) -> Array:
    """(N, 2, 2) covariance of the projection at ``px`` (N, 2) for intrinsics covariance
    ``cov`` (P, P), the aligning rotation removed."""
    L = aligned_sensitivity(camera, px)
    return np.asarray(np.einsum("nip,pq,njq->nij", L, cov, L))


def worst_direction_sigma(C: Array) -> Array:
    """(N,) sqrt of the larger eigenvalue of each 2x2 covariance C (N, 2, 2)."""
    a, b, d = C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]
    lam = 0.5 * (a + d) + np.sqrt(np.clip(0.25 * (a - d) ** 2 + b**2, 0.0, None))
    return np.asarray(np.sqrt(np.clip(lam, 0.0, None)))


def projection_sigma_px(camera: CameraModel, cov: Array, px: ArrayLike) -> Array:
    """(N,) 1-sigma (worst direction) of the projection at ``px`` (N, 2), rotation removed."""
    if not np.all(np.isfinite(cov)):
        return np.full(np.asarray(px).reshape(-1, 2).shape[0], np.inf)
    return worst_direction_sigma(projection_covariance(camera, cov, px))


def projection_diff_px(a: CameraModel, b: CameraModel, px: ArrayLike) -> Array:
    """(N,) |b(R ray_a(q)) - q| at pixels ``px`` (N, 2), R the rotation that best maps a's rays
    through the image grid onto b's."""
    q = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    grid = image_grid(a.width, a.height)
    ra = _rays(a, grid)
    rb = _rays(b, grid)
    ra /= np.linalg.norm(ra, axis=1, keepdims=True)
    rb /= np.linalg.norm(rb, axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(rb.T @ ra)
    R = U @ np.diag([1.0, 1.0, float(np.linalg.det(U @ Vt))]) @ Vt  # rb ~ R ra
    return np.asarray(np.linalg.norm(b.project(_rays(a, q) @ R.T) - q, axis=1))


@dataclass(frozen=True, slots=True, kw_only=True)
class CrossValidation:
    """Two solves from the two halves of the views (even and odd), compared without truth.

    ``rms_px``, ``max_px``: their projection difference over the image grid (rotation removed);
    ``predicted_rms_px``: what the two solves' own uncertainties predict for it
    (sqrt of the grid mean of the trace of the summed covariances). ``ratio``: rms / predicted;
    near 1 the uncertainty is honest, well above it the halves disagree by more than the
    uncertainty admits (unmodelled error: lens model, board, detections).
    """

    n_views: tuple[int, int]
    rms_px: float
    max_px: float
    predicted_rms_px: float
    ratio: float
    verdict: str

    def to_json(self) -> dict[str, Any]:
        return {
            "n_views": list(self.n_views),
            "rms_px": self.rms_px,
            "max_px": self.max_px,
            "predicted_rms_px": self.predicted_rms_px,
            "ratio": self.ratio,
            "verdict": self.verdict,
        }


#: a cross-validation ratio above this says the uncertainty is too small
CV_RATIO_WARN = 2.0


def cross_validation(
    a: CameraModel, cov_a: Array, n_a: int, b: CameraModel, cov_b: Array, n_b: int
) -> CrossValidation:
    """Compare the half-solves ``a`` and ``b`` (intrinsics covariances cov_a, cov_b (P, P))."""
    grid = image_grid(a.width, a.height)
    d = projection_diff_px(a, b, grid)
    Ca = projection_covariance(a, cov_a, grid)
    Cb = projection_covariance(b, cov_b, grid)
    pred = float(np.sqrt(np.mean(np.trace(Ca + Cb, axis1=1, axis2=2))))
    rms = float(np.sqrt(np.mean(d**2)))
    ratio = rms / pred if pred > 0 else float("inf")
    verdict = (
        "the halves agree within their uncertainty"
        if ratio <= CV_RATIO_WARN
        else (
            f"the halves differ by {ratio:.1f} times what their uncertainty predicts: "
            "the lens model or the data hold error the uncertainty does not cover"
        )
    )
    return CrossValidation(
        n_views=(n_a, n_b),
        rms_px=rms,
        max_px=float(np.max(d)),
        predicted_rms_px=pred,
        ratio=ratio,
        verdict=verdict,
    )
