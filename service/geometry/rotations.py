"""Rotation conversions, angles between rotations, and rotation averaging."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]


def quat_xyzw_to_R(q_xyzw: ArrayLike) -> Array:
    """(4,) quaternion (x, y, z, w), normalised here, -> (3, 3) rotation matrix."""
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(4)
    return np.asarray(Rotation.from_quat(q / np.linalg.norm(q)).as_matrix(), dtype=np.float64)


def R_to_quat_xyzw(R: ArrayLike) -> Array:
    """(3, 3) rotation -> (4,) unit quaternion (x, y, z, w) with w >= 0."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    return np.asarray(q if q[3] >= 0 else -q, dtype=np.float64)


def rvec_to_R(rvec: ArrayLike) -> Array:
    """(3,) rotation vector (axis * angle, rad) -> (3, 3) rotation matrix."""
    r = np.asarray(rvec, dtype=np.float64).reshape(3)
    return np.asarray(Rotation.from_rotvec(r).as_matrix(), dtype=np.float64)


def R_to_rvec(R: ArrayLike) -> Array:
    """(3, 3) rotation -> (3,) rotation vector, angle in [0, pi]."""
    return np.asarray(
        Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec(), dtype=np.float64
    )


def rotation_angle_rad(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle (rad, in [0, pi]) of the rotation that takes R_a to R_b.

    Computed from the rotation vector of R_a^T R_b rather than acos(trace), which loses all
    precision for the small angles drift monitoring cares about.
    """
    Ra = np.asarray(R_a, dtype=np.float64)
    Rb = np.asarray(R_b, dtype=np.float64)
    return float(np.linalg.norm(R_to_rvec(Ra.T @ Rb)))


def average_rotations(Rs: ArrayLike, weights: ArrayLike | None = None) -> Array:
    """Chordal L2 mean of (N, 3, 3) rotations: the rotation nearest the weighted matrix mean.

    Robust enough for the clustered rotations of repeated observations; for widely spread
    inputs it is still a well-defined (if not geodesic) mean.
    """
    R = np.asarray(Rs, dtype=np.float64).reshape(-1, 3, 3)
    if R.shape[0] == 0:
        raise ValueError("average_rotations needs at least one rotation")
    w = np.ones(R.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (R.shape[0],) or np.any(w < 0) or not np.any(w > 0):
        raise ValueError("weights must be (N,) non-negative with at least one positive")
    M = np.einsum("n,nij->ij", w, R)  # (3, 3)
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    return np.asarray(U @ D @ Vt, dtype=np.float64)
