"""Poses in the JSON forms of API.md: ``{"matrix": 4x4}`` or ``{"translation", "quaternion_xyzw"}``."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import InvalidPose
from service.geometry import GeometryError, T_from_quat_xyzw, quat_xyzw_from_T, validate_T

Array = NDArray[np.float64]


def parse_pose(obj: object, *, where: str = "pose") -> Array:
    """A JSON pose -> validated (4, 4) transform; InvalidPose names ``where`` and the fault."""
    if not isinstance(obj, dict):
        raise InvalidPose(
            f"{where}: a pose must be an object with 'matrix' (4x4) or 'translation' and "
            f"'quaternion_xyzw', got {type(obj).__name__}",
            details={"field": where},
        )
    try:
        if "matrix" in obj:
            return validate_T(obj["matrix"])
        if "translation" in obj and "quaternion_xyzw" in obj:
            return validate_T(T_from_quat_xyzw(obj["translation"], obj["quaternion_xyzw"]))
    except (GeometryError, TypeError, ValueError) as e:
        raise InvalidPose(f"{where}: {e}", details={"field": where}) from None
    raise InvalidPose(
        f"{where}: a pose needs 'matrix' (4x4, row-major) or both 'translation' and "
        f"'quaternion_xyzw' (got keys {sorted(obj)})",
        details={"field": where},
    )


def pose_json(T: ArrayLike) -> dict[str, Any]:
    """(4, 4) transform -> both JSON forms (what responses carry)."""
    M = np.asarray(T, dtype=np.float64)
    t, q = quat_xyzw_from_T(M)
    return {"matrix": M.tolist(), "translation": t.tolist(), "quaternion_xyzw": q.tolist()}
