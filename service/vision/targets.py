"""Calibration targets: the ChArUco board and AprilTags, in the frames of API.md.

Tag frame: origin at the tag centre, x right and y up as printed, z out of the printed face;
corners top-left, top-right, bottom-right, bottom-left at (-s/2, s/2), (s/2, s/2), (s/2, -s/2),
(-s/2, -s/2) (OpenCV's ArUco order). Board frame: OpenCV's CharucoBoard frame (4.6 and later),
origin at the top-left chessboard corner of the board, x along the squares_x direction,
y down the board, z into the board.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: AprilTag families OpenCV knows, by the name the AprilTag library gives them.
APRILTAG_FAMILIES: dict[str, int] = {
    "tag16h5": cv2.aruco.DICT_APRILTAG_16h5,
    "tag25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "tag36h10": cv2.aruco.DICT_APRILTAG_36h10,
    "tag36h11": cv2.aruco.DICT_APRILTAG_36h11,
}

#: Every ArUco dictionary name OpenCV offers (DICT_4X4_50 ... DICT_ARUCO_ORIGINAL, DICT_APRILTAG_*).
ARUCO_DICTIONARIES: dict[str, int] = {
    name: int(getattr(cv2.aruco, name)) for name in dir(cv2.aruco) if name.startswith("DICT_")
}


@lru_cache(maxsize=64)
def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """A predefined dictionary by name: "DICT_6X6_250", or an AprilTag family such as "tag36h11"."""
    if name in APRILTAG_FAMILIES:
        return cv2.aruco.getPredefinedDictionary(APRILTAG_FAMILIES[name])
    if name not in ARUCO_DICTIONARIES:
        raise ValueError(f"unknown dictionary {name!r}; known: {sorted(ARUCO_DICTIONARIES)}")
    return cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARIES[name])


@dataclass(frozen=True, slots=True, kw_only=True)
class CharucoSpec:
    """A ChArUco board. Lengths in metres: the measured square, not the nominal one."""

    squares_x: int
    squares_y: int
    square_length_m: float
    marker_length_m: float
    dictionary: str
    legacy_pattern: bool = False

    def __post_init__(self) -> None:
        if self.squares_x < 2 or self.squares_y < 2:
            raise ValueError("a ChArUco board needs at least 2x2 squares")
        if not 0 < self.marker_length_m < self.square_length_m:
            raise ValueError("marker_length must be positive and smaller than square_length")
        aruco_dictionary(self.dictionary)

    @property
    def n_corners(self) -> int:
        """Inner chessboard corners: (squares_x - 1) * (squares_y - 1)."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object (cached per spec)."""
        return _cv_board(self)

    def corners_board(self) -> Array:
        """(n_corners, 3) chessboard corners in the board frame, indexed by ChArUco corner id."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    def size_m(self) -> tuple[float, float]:
        """Board extent (width along x, height along y) in metres."""
        return self.squares_x * self.square_length_m, self.squares_y * self.square_length_m


@lru_cache(maxsize=32)
def _cv_board(spec: CharucoSpec) -> cv2.aruco.CharucoBoard:
    board = cv2.aruco.CharucoBoard(
        (spec.squares_x, spec.squares_y),
        spec.square_length_m,
        spec.marker_length_m,
        aruco_dictionary(spec.dictionary),
    )
    board.setLegacyPattern(spec.legacy_pattern)
    return board


@dataclass(frozen=True, slots=True, kw_only=True)
class TagSpec:
    """An AprilTag: family, id, and the edge of its black border in metres."""

    family: str
    tag_id: int
    size_m: float

    def __post_init__(self) -> None:
        if self.family not in APRILTAG_FAMILIES:
            raise ValueError(
                f"unknown tag family {self.family!r}; known: {sorted(APRILTAG_FAMILIES)}"
            )
        if self.size_m <= 0:
            raise ValueError("tag size must be positive")


def tag_corners_tag(size_m: float) -> Array:
    """(4, 3) corners of a tag in its own frame: top-left, top-right, bottom-right, bottom-left."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
