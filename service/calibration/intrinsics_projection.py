"""Projection through a lens model with its Jacobians: the one piece the intrinsics solve, its
refinement and its uncertainty all evaluate (OpenCV's projectPoints / fisheye.projectPoints)."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from service.vision.camera import ModelName

Array = NDArray[np.float64]

#: The intrinsic parameters of each model, in the order of every vector and covariance here.
PARAM_NAMES: dict[str, tuple[str, ...]] = {
    "pinhole": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
    "rational": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
    "fisheye": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
}


def project_with_jacobian(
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


def project_only(
    model: ModelName, obj: Array, rvec: Array, tvec: Array, K: Array, dist: Array
) -> Array:
    """Projection (N, 2) of board points ``obj`` (N, 3) seen at (rvec, tvec)."""
    if model == "fisheye":
        px, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, dist.reshape(1, 4))
    else:
        px, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, dist)
    return np.asarray(px, dtype=np.float64).reshape(-1, 2)
