"""Poses as they appear in JSON and YAML: a 4x4 matrix, or translation + quaternion (xyzw).

A request or a config may give either form; both are validated by the geometry core
(orthonormal within 1e-6, quaternion norm within 1e-3, finite, bottom row 0 0 0 1).
Responses give both forms (:func:`pose_json`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, model_validator
from pydantic_core import PydanticCustomError

from service.geometry import GeometryError, T_from_quat_xyzw, quat_xyzw_from_T, validate_T

Array = NDArray[np.float64]

#: The pydantic error type of a pose that is not a rigid motion (the API answers ``invalid_pose``).
INVALID_POSE = "invalid_pose"


class Pose(BaseModel):
    """``{"matrix": [[4 numbers] x 4]}`` or ``{"translation": [x, y, z], "quaternion_xyzw": [...]}``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    matrix: list[list[float]] | None = None
    translation: list[float] | None = None
    quaternion_xyzw: list[float] | None = None

    @model_validator(mode="after")
    def _is_rigid(self) -> Pose:
        self.T()
        return self

    def T(self) -> Array:
        """The (4, 4) float64 transform; raises a pydantic ``invalid_pose`` error if it is none."""
        try:
            if self.matrix is not None:
                if self.translation is not None or self.quaternion_xyzw is not None:
                    raise GeometryError(
                        "give either matrix or translation + quaternion_xyzw, not both"
                    )
                return validate_T(self.matrix)
            if self.translation is None or self.quaternion_xyzw is None:
                raise GeometryError(
                    "a pose needs matrix (4x4, row-major) or translation [x, y, z] "
                    "with quaternion_xyzw [qx, qy, qz, qw]"
                )
            return T_from_quat_xyzw(self.translation, self.quaternion_xyzw)
        except GeometryError as e:
            raise PydanticCustomError(INVALID_POSE, str(e)) from None

    @classmethod
    def of(cls, T: ArrayLike) -> Pose:
        """A matrix-form pose from a (4, 4) array."""
        return cls(matrix=np.asarray(T, dtype=np.float64).tolist())


def pose_json(T: ArrayLike) -> dict[str, Any]:
    """Both forms of a (4, 4) transform, as responses give them."""
    M = np.asarray(T, dtype=np.float64)
    t, q = quat_xyzw_from_T(M)
    return {"matrix": M.tolist(), "translation": t.tolist(), "quaternion_xyzw": q.tolist()}
