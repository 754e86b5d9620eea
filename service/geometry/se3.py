"""SE(3): building, validating, composing and inverting 4x4 homogeneous transforms."""

from __future__ import annotations

from functools import reduce

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry.rotations import R_to_quat_xyzw, R_to_rvec, quat_xyzw_to_R, rvec_to_R

Array = NDArray[np.float64]

ORTHONORMAL_TOL = 1e-6
QUATERNION_NORM_TOL = 1e-3


class GeometryError(ValueError):
    """A transform or rotation that is not a valid rigid motion; the message says why."""


def make_T(R: ArrayLike, t: ArrayLike) -> Array:
    """(3, 3) rotation and (3,) translation (m) -> (4, 4) transform."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def validate_T(T: ArrayLike, *, tol: float = ORTHONORMAL_TOL) -> Array:
    """Return T as a (4, 4) float64 array, or raise GeometryError saying what is wrong.

    Checks: shape, finiteness, bottom row exactly 0 0 0 1, R^T R = I within ``tol`` and
    det(R) = +1 (a reflection is not a rigid motion).
    """
    try:
        M = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise GeometryError(f"a pose must be a 4x4 matrix of numbers ({e})") from None
    if M.shape != (4, 4):
        raise GeometryError(f"a pose must be a 4x4 matrix, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise GeometryError("a pose must contain only finite numbers (found NaN or infinity)")
    if not np.array_equal(M[3], np.array([0.0, 0.0, 0.0, 1.0])):
        raise GeometryError(f"a pose's bottom row must be [0, 0, 0, 1], got {M[3].tolist()}")
    R = M[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > tol:
        raise GeometryError(
            f"the rotation part is not orthonormal (max |R^T R - I| = {err:.3g} > {tol:g})"
        )
    if np.linalg.det(R) < 0:
        raise GeometryError("the rotation part is a reflection (det(R) = -1)")
    return M


def invert(T: ArrayLike) -> Array:
    """Inverse of a rigid (4, 4) transform (uses R^T, not a general inverse)."""
    M = np.asarray(T, dtype=np.float64)
    R = M[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ M[:3, 3]
    return out


def compose(*Ts: ArrayLike) -> Array:
    """T_a_b @ T_b_c @ ... in the order given; compose() is the identity."""
    mats = [np.asarray(T, dtype=np.float64) for T in Ts]
    return reduce(np.matmul, mats, np.eye(4))


def transform_points(T_a_b: ArrayLike, p_b: ArrayLike) -> Array:
    """Map (N, 3) points from frame b to frame a."""
    T = np.asarray(T_a_b, dtype=np.float64)
    p = np.asarray(p_b, dtype=np.float64).reshape(-1, 3)
    return np.asarray(p @ T[:3, :3].T + T[:3, 3], dtype=np.float64)


def T_from_rvec_tvec(rvec: ArrayLike, tvec: ArrayLike) -> Array:
    """OpenCV's (rvec, tvec) -> (4, 4); solvePnP's output is T_cam_object."""
    return make_T(rvec_to_R(rvec), tvec)


def rvec_tvec_from_T(T: ArrayLike) -> tuple[Array, Array]:
    """(4, 4) -> ((3,) rvec, (3,) tvec)."""
    M = np.asarray(T, dtype=np.float64)
    return R_to_rvec(M[:3, :3]), M[:3, 3].copy()


def T_from_quat_xyzw(
    translation: ArrayLike, q_xyzw: ArrayLike, *, tol: float = QUATERNION_NORM_TOL
) -> Array:
    """(3,) translation and (4,) quaternion (x, y, z, w) -> (4, 4).

    A quaternion whose norm is off by more than ``tol`` is refused rather than silently
    normalised: it usually means the fields were sent in the wrong order or units.
    """
    t = np.asarray(translation, dtype=np.float64).reshape(-1)
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or q.shape != (4,):
        raise GeometryError("translation needs 3 numbers and quaternion_xyzw 4")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise GeometryError("a pose must contain only finite numbers (found NaN or infinity)")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > tol:
        raise GeometryError(f"quaternion_xyzw must have unit norm (|q| = {n:.6g})")
    return make_T(quat_xyzw_to_R(q), t)


def quat_xyzw_from_T(T: ArrayLike) -> tuple[Array, Array]:
    """(4, 4) -> ((3,) translation, (4,) quaternion xyzw with w >= 0)."""
    M = np.asarray(T, dtype=np.float64)
    return M[:3, 3].copy(), R_to_quat_xyzw(M[:3, :3])


def translation_distance_m(T_a: ArrayLike, T_b: ArrayLike) -> float:
    """|t_a - t_b| in metres."""
    A = np.asarray(T_a, dtype=np.float64)
    B = np.asarray(T_b, dtype=np.float64)
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
