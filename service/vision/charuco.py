"""ChArUco board detection and board poses (OpenCV 5 ``CharucoDetector``).

Corners are in OpenCV's pixel-centre convention and are indexed by ChArUco corner id, the row
of ``CharucoSpec.corners_board()``. ``legacy_pattern`` boards (OpenCV < 4.6 prints with an even
number of rows) are handled by the spec's board object.

A frame is kept for calibration when at least half the board's corners were found (fewer
corners pin the board's pose poorly; the industrial_calibration set shows views with 4-13 of 24
corners giving PnP poses millimetres off). The fraction is a parameter everywhere
(``min_fraction``): sets whose views each show a small part of a large board need it lower.
Every dropped frame carries its reason.

A board printed colour-inverted (white squares and markers on black) is read with
``inverted=True``; :func:`looks_inverted` tells when an image that shows no marker of the board
shows it once inverted, so a caller can say so instead of blaming the board spec.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from service.errors import InvalidImage
from service.geometry import T_from_rvec_tvec
from service.vision.camera import CameraModel
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]

#: A frame is kept when it shows at least this fraction of the board's inner corners.
MIN_CORNER_FRACTION = 0.5


@dataclass(frozen=True, slots=True, kw_only=True)
class CharucoDetection:
    """The board in one image.

    ids: (N,) int32 ChArUco corner ids, ascending; corners_px: (N, 2) float64;
    n_markers: ArUco markers of the board decoded; image_size: (width, height).
    """

    ids: NDArray[np.int32] = field(repr=False)
    corners_px: Array = field(repr=False)
    n_markers: int
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        ids = np.asarray(self.ids, dtype=np.int32).reshape(-1)
        c = np.asarray(self.corners_px, dtype=np.float64).reshape(-1, 2)
        if ids.shape[0] != c.shape[0]:
            raise ValueError("ids and corners_px must have the same length")
        order = np.argsort(ids, kind="stable")
        object.__setattr__(self, "ids", ids[order])
        object.__setattr__(self, "corners_px", c[order])

    @property
    def n_corners(self) -> int:
        return int(self.ids.shape[0])

    def object_points(self, spec: CharucoSpec) -> Array:
        """(N, 3) board-frame points of the detected corners."""
        return spec.corners_board()[self.ids]


@dataclass(frozen=True, slots=True, kw_only=True)
class DroppedFrame:
    """A frame not used, with why (index into the input sequence, and its name if given)."""

    index: int
    name: str
    reason: str


@dataclass(frozen=True, slots=True, kw_only=True)
class CharucoFrames:
    """Detections of a sequence of images: the kept frames (with input indices) and the dropped."""

    indices: tuple[int, ...]
    names: tuple[str, ...]
    detections: tuple[CharucoDetection, ...]
    dropped: tuple[DroppedFrame, ...]
    image_size: tuple[int, int] | None


def to_gray(image: NDArray[np.generic]) -> NDArray[np.uint8]:
    """Gray uint8 from a gray/BGR/BGRA 8- or 16-bit array; InvalidImage for anything else."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2 or img.shape[0] < 16 or img.shape[1] < 16:
        raise InvalidImage(f"expected a gray or colour image of at least 16x16 px, got {img.shape}")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise InvalidImage(f"expected an 8- or 16-bit image, got {img.dtype}")
    return np.ascontiguousarray(img)


def decode_image(data: bytes, name: str = "image") -> NDArray[np.uint8]:
    """Encoded bytes (PNG, JPEG, ...) to a gray uint8 image; InvalidImage if they are not one."""
    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise InvalidImage(f"{name} is not an image OpenCV can decode (PNG, JPEG, TIFF, BMP...)")
    return to_gray(img)


def _detector(spec: CharucoSpec) -> cv2.aruco.CharucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
    return cv2.aruco.CharucoDetector(spec.cv_board(), cv2.aruco.CharucoParameters(), params)


def detect_charuco(
    image: NDArray[np.generic], spec: CharucoSpec, *, inverted: bool = False
) -> CharucoDetection:
    """Every ChArUco corner of ``spec`` visible in ``image`` (possibly none).

    ``inverted``: the print is white-on-black; the gray image is inverted before detection.
    """
    gray = to_gray(image)
    if inverted:
        gray = np.ascontiguousarray(255 - gray, dtype=np.uint8)
    corners, ids, _marker_corners, marker_ids = _detector(spec).detectBoard(gray)
    n_markers = 0 if marker_ids is None else int(np.asarray(marker_ids).size)
    size = (int(gray.shape[1]), int(gray.shape[0]))
    if ids is None or corners is None or len(ids) == 0:
        return CharucoDetection(
            ids=np.zeros(0, np.int32),
            corners_px=np.zeros((0, 2)),
            n_markers=n_markers,
            image_size=size,
        )
    return CharucoDetection(
        ids=np.asarray(ids, dtype=np.int32).reshape(-1),
        corners_px=np.asarray(corners, dtype=np.float64).reshape(-1, 2),
        n_markers=n_markers,
        image_size=size,
    )


def looks_inverted(
    image: NDArray[np.generic], spec: CharucoSpec, *, inverted: bool = False
) -> bool:
    """True when ``image``, read with ``inverted`` as given, shows no marker of the board but
    the opposite reading does (a colour-inverted print read as a normal one, or the reverse)."""
    if detect_charuco(image, spec, inverted=inverted).n_markers > 0:
        return False
    return detect_charuco(image, spec, inverted=not inverted).n_markers > 0


def drop_reason(det: CharucoDetection, spec: CharucoSpec, min_fraction: float) -> str | None:
    """Why ``det`` is not usable for calibration (under ``min_fraction`` of the corners), or None."""
    if not 0.0 < min_fraction <= 1.0:
        raise ValueError(f"the minimum corner fraction must be in (0, 1], got {min_fraction}")
    need = max(1, int(np.ceil(min_fraction * spec.n_corners - 1e-9)))
    if det.n_markers == 0:
        return (
            f"no {spec.dictionary} marker of the board found (check the board's dictionary, "
            "or the image shows no board)"
        )
    if det.n_corners < need:
        return (
            f"{det.n_corners} of {spec.n_corners} corners found ({det.n_markers} markers), "
            f"fewer than {_fraction_words(min_fraction)} (need {need}); check "
            "squares_x/squares_y/legacy_pattern if every frame is short"
        )
    return None


def _fraction_words(f: float) -> str:
    return "half" if f == 0.5 else f"{100 * f:g} %"


def detect_frames(
    images: Sequence[NDArray[np.generic]],
    spec: CharucoSpec,
    *,
    names: Sequence[str] | None = None,
    min_fraction: float = MIN_CORNER_FRACTION,
    inverted: bool = False,
) -> CharucoFrames:
    """Detect the board in every image; keep frames with at least ``min_fraction`` of corners.

    All kept frames must share the first kept frame's size; others are dropped with that reason.
    ``inverted``: the print is white-on-black (see :func:`detect_charuco`).
    """
    if names is not None and len(names) != len(images):
        raise ValueError("names must be as long as images")
    idx: list[int] = []
    kept_names: list[str] = []
    dets: list[CharucoDetection] = []
    dropped: list[DroppedFrame] = []
    size: tuple[int, int] | None = None
    for i, img in enumerate(images):
        name = names[i] if names is not None else f"frame {i}"
        det = detect_charuco(img, spec, inverted=inverted)
        reason = drop_reason(det, spec, min_fraction)
        if reason is None and size is not None and det.image_size != size:
            reason = f"image size {det.image_size} differs from the first frame's {size}"
        if reason is not None:
            dropped.append(DroppedFrame(index=i, name=name, reason=reason))
            continue
        size = det.image_size
        idx.append(i)
        kept_names.append(name)
        dets.append(det)
    return CharucoFrames(
        indices=tuple(idx),
        names=tuple(kept_names),
        detections=tuple(dets),
        dropped=tuple(dropped),
        image_size=size,
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardPose:
    """The board's pose in the camera frame from one detection; rms_px of the PnP fit."""

    T_camera_board: Array = field(repr=False)
    rms_px: float
    n_corners: int


def board_pose(det: CharucoDetection, spec: CharucoSpec, camera: CameraModel) -> BoardPose:
    """PnP of the board (iterative, on undistorted corners, so every lens model works).

    Needs at least 4 corners not all on one line; raises ValueError otherwise.
    """
    if det.n_corners < 4:
        raise ValueError(f"board pose needs at least 4 corners, got {det.n_corners}")
    obj = det.object_points(spec)  # (N, 3)
    norm = camera.normalize(det.corners_px)  # (N, 2)
    # Collinear corners (a single row) leave the pose undetermined.
    centred = obj[:, :2] - obj[:, :2].mean(axis=0)
    if np.linalg.matrix_rank(centred, tol=1e-9) < 2:
        raise ValueError("board pose needs corners from more than one row and column")
    eye = np.eye(3)
    ok, rvec, tvec = cv2.solvePnP(obj, norm.reshape(-1, 1, 2), eye, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise ValueError("solvePnP failed on the board corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, norm.reshape(-1, 1, 2), eye, None, rvec, tvec)
    T = T_from_rvec_tvec(rvec.reshape(3), tvec.reshape(3))
    p_cam = obj @ T[:3, :3].T + T[:3, 3]
    err = camera.project(p_cam) - det.corners_px
    rms = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    return BoardPose(T_camera_board=T, rms_px=rms, n_corners=det.n_corners)
