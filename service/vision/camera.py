"""Camera models (pinhole, rational, fisheye) as OpenCV defines them.

Pixel convention: (0, 0) is the centre of the top-left pixel (OpenCV's).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
ModelName = Literal["pinhole", "rational", "fisheye"]

#: Number of distortion coefficients per model, in OpenCV's order.
DIST_LENGTH: dict[str, int] = {"pinhole": 5, "rational": 8, "fisheye": 4}
#: ROS ``distortion_model`` names for each model.
ROS_DISTORTION_MODEL: dict[str, str] = {
    "pinhole": "plumb_bob",
    "rational": "rational_polynomial",
    "fisheye": "equidistant",
}

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraModel:
    """Intrinsics of one camera at one resolution.

    K: (3, 3) float64; dist: (5,) pinhole, (8,) rational or (4,) fisheye, in OpenCV's order.
    """

    model: ModelName
    width: int
    height: int
    K: Array = field(repr=False)
    dist: Array = field(repr=False)

    def __post_init__(self) -> None:
        if self.model not in DIST_LENGTH:
            raise ValueError(f"model must be one of {sorted(DIST_LENGTH)}, got {self.model!r}")
        K = np.asarray(self.K, dtype=np.float64)
        d = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError("K must be a finite 3x3 matrix")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1 or K[1, 0] or K[2, 0] or K[2, 1]:
            raise ValueError("K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        if d.shape != (DIST_LENGTH[self.model],) or not np.all(np.isfinite(d)):
            raise ValueError(
                f"a {self.model} camera has {DIST_LENGTH[self.model]} finite distortion "
                f"coefficients, got {d.size}"
            )
        if self.width <= 0 or self.height <= 0:
            raise ValueError("width and height must be positive")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", d)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    def project(self, p_cam: ArrayLike) -> Array:
        """(N, 3) points in the camera frame -> (N, 2) pixels. Points behind the camera give NaN."""
        p = np.asarray(p_cam, dtype=np.float64).reshape(-1, 3)
        out = np.full((p.shape[0], 2), np.nan)
        front = p[:, 2] > 1e-9
        if not np.any(front):
            return out
        obj = p[front].reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.model == "fisheye":
            px, _ = cv2.fisheye.projectPoints(obj, zero, zero, self.K, self.dist.reshape(1, 4))
        else:
            px, _ = cv2.projectPoints(obj, zero, zero, self.K, self.dist)
        out[front] = px.reshape(-1, 2)
        return out

    def normalize(self, px: ArrayLike) -> Array:
        """(N, 2) pixels -> (N, 2) undistorted normalised coordinates (x/z, y/z)."""
        pts = np.asarray(px, dtype=np.float64).reshape(-1, 1, 2)
        if pts.shape[0] == 0:
            return np.zeros((0, 2))
        if self.model == "fisheye":
            n = cv2.fisheye.undistortPoints(
                pts, self.K, self.dist.reshape(1, 4), criteria=_UNDISTORT_CRITERIA
            )
        else:
            n = cv2.undistortPoints(pts, self.K, self.dist, None, None, None, _UNDISTORT_CRITERIA)
        return np.asarray(n, dtype=np.float64).reshape(-1, 2)

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same lens at another resolution (a binned or resized stream).

        Under the pixel-centre convention, pixel centres map as u' = (u + 0.5) * s - 0.5, so
        fx' = fx * sx and cx' = (cx + 0.5) * sx - 0.5 (likewise y). Distortion, which acts on
        normalised coordinates, is unchanged.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 1] *= sy
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return CameraModel(model=self.model, width=width, height=height, K=K, dist=self.dist)
