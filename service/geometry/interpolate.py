"""Interpolation of a timestamped pose series (linear translation, slerp rotation)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

Array = NDArray[np.float64]


def interpolate_poses(times_s: ArrayLike, T_series: ArrayLike, query_s: ArrayLike) -> Array:
    """Poses at ``query_s`` (M,) from a series ``T_series`` (N, 4, 4) sampled at ``times_s`` (N,).

    ``times_s`` must be strictly increasing. Queries outside [times_s[0], times_s[-1]] raise
    ValueError: extrapolating robot motion would invent data.
    """
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    T = np.asarray(T_series, dtype=np.float64).reshape(-1, 4, 4)
    q = np.asarray(query_s, dtype=np.float64).reshape(-1)
    if t.shape[0] != T.shape[0] or t.shape[0] < 1:
        raise ValueError("times_s and T_series must have the same non-zero length")
    if t.shape[0] > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("times_s must be strictly increasing")
    if q.size and (q.min() < t[0] or q.max() > t[-1]):
        raise ValueError(
            f"query times [{q.min():.6f}, {q.max():.6f}] s leave the series "
            f"[{t[0]:.6f}, {t[-1]:.6f}] s"
        )
    out = np.tile(np.eye(4), (q.shape[0], 1, 1))  # (M, 4, 4)
    if t.shape[0] == 1:
        out[:] = T[0]
        return out
    for axis in range(3):
        out[:, axis, 3] = np.interp(q, t, T[:, axis, 3])
    slerp = Slerp(t, Rotation.from_matrix(T[:, :3, :3]))
    out[:, :3, :3] = slerp(q).as_matrix()
    return out
