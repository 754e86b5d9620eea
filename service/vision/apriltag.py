"""Fixed-AprilTag detection and tag poses, in OpenCV's pixel and tag conventions.

Chosen by measurement (bench/bench_detection.py, 1280x720 renders, 60 mm tags at 1 m):
- decoding by AprilTag 3 (pupil-apriltags): full recall, no false positives, and the small
  tags of the NASA photos that OpenCV's ArucoDetector misses; its decimation and edge
  refinement are chosen per tag from its expected size (:mod:`service.vision.detector_config`). Its
  corners carry AprilTag's +0.5 px pixel-centre offset (it puts the centre of the top-left
  pixel at (0.5, 0.5), OpenCV at (0, 0); AprilRobotics/apriltag#121), removed here.
- then an edge-line refinement of our own (:func:`refine_corners`): lines fitted to each edge's
  sub-pixel profile crossings, in undistorted coordinates, intersected. About 0.02-0.04 px
  median corner error against ~0.06 px for AprilTag's corners and 0.34 px for ArucoDetector
  with sub-pixel refinement (whose corners sit inside the black square and bias depth by
  several millimetres at 1 m).
- AprilTag's cost (about 0.05 us per pixel at decimate 2) is paid on small regions for fixed
  cameras: given where each tag should appear, the detector runs on padded crops around those
  places first, and on the whole frame only for tags it did not find there.

Poses come from ``cv2.solvePnP(SOLVEPNP_IPPE_SQUARE)`` on corners undistorted through the camera
model (``CameraModel.normalize``) with an identity camera matrix, so pinhole, rational and fisheye
lenses all go through the same solver. One AprilTag detector is kept per thread and config (the
C detector is not re-entrant), so a thread pool can call :func:`detect_tags` concurrently.
"""

from __future__ import annotations

import atexit
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np
import pupil_apriltags
from numpy.typing import NDArray

from service.errors import InvalidImage
from service.geometry import transform_points
from service.vision.camera import CameraModel
from service.vision.detector_config import DetectionSettings, DetectorConfig, shortest_side_px
from service.vision.targets import tag_corners_tag

__all__ = [
    "APRILTAG_PIXEL_OFFSET_PX",
    "DetectionSettings",
    "DetectorConfig",
    "TagCorners",
    "TagDetection",
    "TagDetectionFailed",
    "detect_corners",
    "detect_tags",
    "expected_corners_px",
    "predicted_regions",
    "refine_corners",
    "tag_pose",
    "to_gray_u8",
]

Array = NDArray[np.float64]

#: AprilTag's corners are offset by this much (px, both axes) from OpenCV's pixel-centre
#: convention in libapriltag 3.1 (the version pupil-apriltags bundles); measured in
#: bench/bench_detection.py and in tests/vision/test_apriltag.py.
APRILTAG_PIXEL_OFFSET_PX = 0.5

# AprilTag returns the corners of a tag printed from OpenCV's DICT_APRILTAG_* images as
# top-right, top-left, bottom-left, bottom-right (its tag frame has x mirrored relative to ours);
# OpenCV's order (API.md) is top-left, top-right, bottom-right, bottom-left. Measured on renders:
# tests/vision/test_apriltag.py checks it against OpenCV's own detector.
_APRILTAG_TO_OPENCV_ORDER = (1, 0, 3, 2)

_PROFILE_STEP_PX = 0.2
_MIN_EDGE_CONTRAST = 10.0  # grey levels between the black border and the quiet zone
_MAX_REFINE_MOVE_PX = 1.5  # a refinement that moves a corner further failed


class TagDetectionFailed(InvalidImage):
    """The image cannot go through the detector (wrong type, shape or size for the camera)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class TagCorners:
    """One decoded tag in an image. ``corners_px`` (4, 2) float64: OpenCV order and convention."""

    tag_id: int
    corners_px: Array = field(repr=False)
    decision_margin: float
    hamming: int


@dataclass(frozen=True, slots=True, kw_only=True)
class TagDetection:
    """One tag with its pose.

    ``corners_px`` (4, 2) float64: top-left, top-right, bottom-right, bottom-left as printed, in
    OpenCV's pixel-centre convention. ``T_cam_tag`` (4, 4): the tag in the camera frame.
    ``reprojection_error_px``: RMS over the four corners of the pose's reprojection.
    ``from_roi``: found inside a predicted region (False: whole-frame search).
    """

    tag_id: int
    corners_px: Array = field(repr=False)
    T_cam_tag: Array = field(repr=False)
    reprojection_error_px: float
    decision_margin: float
    size_m: float
    from_roi: bool = False


_local = threading.local()
_all_detectors: list[pupil_apriltags.Detector] = []
_all_lock = threading.Lock()


@atexit.register
def _leak_detectors_at_exit() -> None:
    # libapriltag 3.1 (as pupil-apriltags binds it) can crash while freeing several detectors of
    # one family; every detector lives until exit, and the OS frees them instead.
    with _all_lock:
        for det in _all_detectors:
            det.tag_detector_ptr = None


def _detector(cfg: DetectorConfig) -> pupil_apriltags.Detector:
    # The C detector keeps scratch state per instance: one instance per thread and config.
    cache: dict[DetectorConfig, pupil_apriltags.Detector] | None = getattr(_local, "cache", None)
    if cache is None:
        cache = {}
        _local.cache = cache
    det = cache.get(cfg)
    if det is None:
        det = pupil_apriltags.Detector(
            families=cfg.family,
            nthreads=1,
            quad_decimate=cfg.quad_decimate,
            quad_sigma=cfg.quad_sigma,
            refine_edges=int(cfg.refine_edges),
            decode_sharpening=cfg.decode_sharpening,
        )
        cache[cfg] = det
        with _all_lock:
            _all_detectors.append(det)
    return det


def to_gray_u8(image: NDArray[np.generic]) -> NDArray[np.uint8]:
    """Gray uint8 from gray/BGR/BGRA, 8- or 16-bit. Raises TagDetectionFailed otherwise.

    16-bit images are shifted right just enough for their brightest pixel to fit in 8 bits.
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        img = cv2.cvtColor(img, code)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2 or img.shape[0] < 8 or img.shape[1] < 8:
        raise TagDetectionFailed(
            f"expected a gray or colour image of at least 8x8 px, got shape {img.shape}"
        )
    if img.dtype == np.uint16:
        # Keep the top 8 significant bits of what the sensor uses (12-bit data in 16-bit
        # containers is common): a linear scaling, which is all the detector needs.
        shift = max(int(img.max()).bit_length() - 8, 0)
        img = (img >> shift).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise TagDetectionFailed(f"expected an 8- or 16-bit image, got {img.dtype}")
    return np.ascontiguousarray(img)


def detect_corners(
    gray: NDArray[np.uint8], cfg: DetectorConfig, *, offset_px: tuple[int, int] = (0, 0)
) -> list[TagCorners]:
    """Every tag of the family in ``gray`` (uint8, 2-D), corners shifted by ``offset_px`` (x, y)."""
    out: list[TagCorners] = []
    for d in _detector(cfg).detect(gray):
        if d.hamming > cfg.max_hamming or d.decision_margin < cfg.min_decision_margin:
            continue
        c = np.asarray(d.corners, dtype=np.float64)[list(_APRILTAG_TO_OPENCV_ORDER)]  # (4, 2)
        c = c - APRILTAG_PIXEL_OFFSET_PX + np.asarray(offset_px, dtype=np.float64)
        out.append(
            TagCorners(
                tag_id=int(d.tag_id),
                corners_px=c,
                decision_margin=float(d.decision_margin),
                hamming=int(d.hamming),
            )
        )
    return out


def refine_corners(
    gray: NDArray[np.uint8], corners_px: Array, camera: CameraModel, *, samples_per_edge: int = 24
) -> Array | None:
    """Sub-pixel corners (4, 2) from the tag's four edges, or None if an edge cannot be found.

    Along each edge, intensity profiles across it (every 0.2 px, over +-0.45 of a cell: inside
    the one-cell black border, out into the white quiet zone) locate the edge where the profile
    crosses the midpoint of its dark and light ends. The edge points are undistorted through the
    camera model, where tag edges are straight, fitted with a total-least-squares line, and the
    corners are the lines' intersections projected back into the image. The fit uses every
    sample along the ~N px edge, which averages out the pixel noise a corner detector sees.
    """
    c = np.asarray(corners_px, dtype=np.float64)  # (4, 2)
    side = float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))
    reach = float(np.clip(0.45 * side / 8.0, 0.8, 3.0))
    offs = np.arange(-reach, reach + 1e-9, _PROFILE_STEP_PX)  # (S,) along the outward normal
    a, b = c, np.roll(c, -1, axis=0)  # edge i runs from corner i to corner i + 1
    d = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)  # (4, 2)
    n = np.stack([d[:, 1], -d[:, 0]], axis=1)  # (4, 2) a normal of each edge
    outward = np.sum(n * ((a + b) / 2 - c.mean(axis=0)), axis=1) < 0
    n[outward] *= -1
    s = np.linspace(0.12, 0.88, samples_per_edge)  # (K,) away from the corners
    base = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]  # (4, K, 2)
    pts = base[:, :, None, :] + offs[None, None, :, None] * n[:, None, None, :]  # (4, K, S, 2)
    flat = pts.reshape(-1, offs.size, 2).astype(np.float32)  # (4K, S, 2)
    prof = cv2.remap(
        gray, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    ).astype(np.float64)  # (4K, S)
    dark, light = prof[:, :3].mean(axis=1), prof[:, -3:].mean(axis=1)
    mid = 0.5 * (dark + light)
    above = prof > mid[:, None]
    up = ~above[:, :-1] & above[:, 1:]  # (4K, S-1) dark->light crossings
    j = np.argmax(up, axis=1)
    rows = np.arange(prof.shape[0])
    ok = (up.sum(axis=1) == 1) & (light - dark > _MIN_EDGE_CONTRAST)
    p0, p1 = prof[rows, j], prof[rows, j + 1]
    frac = (mid - p0) / np.where(p1 > p0, p1 - p0, 1.0)
    t = offs[j] + frac * _PROFILE_STEP_PX  # (4K,) edge offset along the normal
    edge_px = base.reshape(-1, 2) + t[:, None] * np.repeat(n, samples_per_edge, axis=0)
    counts = ok.reshape(4, samples_per_edge).sum(axis=1)
    if np.any(counts < 4):
        return None
    e = camera.normalize(edge_px[ok])  # (M, 2) undistorted: tag edges are straight here
    edge_of = np.repeat(np.arange(4), samples_per_edge)[ok]
    # Total-least-squares line per edge from the 2x2 scatter matrix, for all four at once.
    m = np.stack([np.bincount(edge_of, e[:, k], 4) for k in (0, 1)], axis=1) / counts[:, None]
    r = e - m[edge_of]
    sxx = np.bincount(edge_of, r[:, 0] ** 2, 4)
    syy = np.bincount(edge_of, r[:, 1] ** 2, 4)
    sxy = np.bincount(edge_of, r[:, 0] * r[:, 1], 4)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # (4,) direction of each line
    nx, ny = -np.sin(theta), np.cos(theta)  # (4,) unit normals
    dist = nx * m[:, 0] + ny * m[:, 1]
    # Corner i is where edge i - 1 meets edge i (Cramer's rule on the two normal equations).
    p_ = np.array([3, 0, 1, 2])
    det = nx[p_] * ny - ny[p_] * nx
    if np.any(np.abs(det) < 1e-6):
        return None
    xy = np.empty((4, 3))
    xy[:, 0] = (dist[p_] * ny - ny[p_] * dist) / det
    xy[:, 1] = (nx[p_] * dist - dist[p_] * nx) / det
    xy[:, 2] = 1.0
    out = camera.project(xy)  # (4, 2)
    if (
        not np.all(np.isfinite(out))
        or np.max(np.linalg.norm(out - c, axis=1)) > _MAX_REFINE_MOVE_PX
    ):
        return None
    return out


def tag_pose(corners_px: Array, size_m: float, camera: CameraModel) -> tuple[Array, float] | None:
    """``(T_cam_tag, rms reprojection px)`` from (4, 2) corners, or None if PnP fails."""
    obj = tag_corners_tag(size_m)  # (4, 3)
    norm = camera.normalize(corners_px)  # (4, 2) undistorted x/z, y/z
    if not np.all(np.isfinite(norm)):
        return None
    ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        obj, norm.reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    if not ok or len(rvecs) == 0:
        return None
    best: tuple[Array, float] | None = None
    for rvec, tvec in zip(rvecs, tvecs, strict=True):
        # cv2.Rodrigues, not geometry.T_from_rvec_tvec: the same matrix (to 1e-16) at a quarter
        # of the cost, on the per-frame path
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
        T[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
        if T[2, 3] <= 0:
            continue
        proj = camera.project(transform_points(T, obj))  # (4, 2)
        err = float(np.sqrt(np.mean(np.sum((proj - corners_px) ** 2, axis=1))))
        if np.isfinite(err) and (best is None or err < best[1]):
            best = (T, err)
    return best


def predicted_regions(
    expected_px: Mapping[int, Array], cfg: DetectorConfig, width: int, height: int
) -> dict[int, tuple[int, int, int, int]]:
    """Per tag id, the crop ``(x0, y0, x1, y1)`` (exclusive ends) around its expected corners.

    Tags whose expected corners are not finite or fall wholly outside the image get no region.
    """
    out: dict[int, tuple[int, int, int, int]] = {}
    for tag_id, c in expected_px.items():
        c = np.asarray(c, dtype=np.float64).reshape(-1, 2)
        if c.shape[0] == 0 or not np.all(np.isfinite(c)):
            continue
        lo, hi = c.min(axis=0), c.max(axis=0)
        pad = max(cfg.roi_pad_min_px, cfg.roi_pad_frac * float(np.max(hi - lo)))
        x0 = int(np.floor(max(lo[0] - pad, 0)))
        y0 = int(np.floor(max(lo[1] - pad, 0)))
        x1 = int(np.ceil(min(hi[0] + pad + 1, width)))
        y1 = int(np.ceil(min(hi[1] + pad + 1, height)))
        if x1 - x0 >= 8 and y1 - y0 >= 8:
            out[tag_id] = (x0, y0, x1, y1)
    return out


def _nearest(cands: Iterable[TagCorners], target: Array) -> TagCorners | None:
    best, best_d = None, np.inf
    for c in cands:
        d = float(np.linalg.norm(c.corners_px.mean(axis=0) - target.mean(axis=0)))
        if d < best_d:
            best, best_d = c, d
    return best


def _attempts(
    cfg: DetectorConfig | DetectionSettings, side_px: float | None
) -> tuple[DetectorConfig, ...]:
    return (cfg,) if isinstance(cfg, DetectorConfig) else cfg.attempts(side_px)


def _whole_frame(
    cfg: DetectorConfig | DetectionSettings, sides_px: list[float | None]
) -> DetectorConfig:
    """The settings of a whole-frame search for tags expected at ``sides_px`` (None: unknown)."""
    if isinstance(cfg, DetectorConfig):
        return cfg
    return cfg.whole_frame(sides_px)


def detect_tags(
    image: NDArray[np.generic],
    camera: CameraModel,
    *,
    size_m: float | Mapping[int, float],
    cfg: DetectorConfig | DetectionSettings | None = None,
    ids: Iterable[int] | None = None,
    expected_px: Mapping[int, Array] | None = None,
) -> list[TagDetection]:
    """Detect tags and estimate their poses, sorted by id.

    ``size_m``: one edge length for every tag, or a per-id mapping (ids missing from it are
    ignored). ``ids``: accept only these ids (default: the mapping's keys, else the ids of
    ``expected_px``, else every id).
    ``cfg``: one :class:`DetectorConfig` for everything, or a camera's
    :class:`DetectionSettings`, which gives each tag the settings for its expected shortest
    side (and a whole-frame search those of the smallest tag it looks for, but not smaller
    than ``min_tag_px``, which also stands for a tag with no expected place). Default:
    ``DetectorConfig()``.
    ``expected_px``: per tag id, its expected (4, 2) corners (from a reference pose projected
    through the camera); those tags are searched in padded crops first (with each of the
    tag's settings in turn until one finds it), and the whole frame is searched only if one
    expected fully inside the image is missing there, or if ``ids`` (or the size mapping) names
    a tag with no expected place (give the ee tag's place from FK to keep the fast path).
    Without ``expected_px`` the whole frame is searched. A tag id seen more than once keeps the
    detection nearest its expected place, else the one with the highest decision margin.
    """
    cfg = cfg or DetectorConfig()
    gray = to_gray_u8(image)
    h, w = gray.shape
    if (w, h) != (camera.width, camera.height):
        raise TagDetectionFailed(
            f"image is {w}x{h} px but the camera model is {camera.width}x{camera.height}; "
            "rescale the model with CameraModel.scaled"
        )
    sizes = dict(size_m) if isinstance(size_m, Mapping) else None
    allowed = set(ids) if ids is not None else (set(sizes) if sizes is not None else None)

    def wanted(t: TagCorners) -> bool:
        return allowed is None or t.tag_id in allowed

    found: dict[int, tuple[TagCorners, bool, DetectorConfig]] = {}
    expected = {k: np.asarray(v, dtype=np.float64) for k, v in (expected_px or {}).items()}
    expected = {k: v for k, v in expected.items() if allowed is None or k in allowed}
    side_px = {k: shortest_side_px(v) if v.shape == (4, 2) else None for k, v in expected.items()}
    first = _attempts(cfg, None)[0]  # region padding and family are the same in every attempt
    regions = predicted_regions(expected, first, w, h)
    for tag_id, (x0, y0, x1, y1) in regions.items():
        for attempt in _attempts(cfg, side_px[tag_id]):
            cands = [
                t
                for t in detect_corners(gray[y0:y1, x0:x1], attempt, offset_px=(x0, y0))
                if t.tag_id == tag_id
            ]
            best = _nearest(cands, expected[tag_id])
            if best is not None:
                found[tag_id] = (best, True, attempt)
                break

    if allowed is None and expected:
        allowed = set(expected)
    unplaced = allowed is not None and bool(allowed - set(expected))
    # A tag expected (partly) outside the image is not looked for in the whole frame: it is
    # out of view, not lost, and searching for it would cost the full-frame time every frame.
    in_view = {
        k
        for k, c in expected.items()
        if np.all(np.isfinite(c))
        and np.all((c >= 0) & (c <= np.array([w - 1, h - 1], dtype=np.float64)))
    }
    lost = [k for k in in_view if k not in found]
    if not expected or unplaced or lost:
        sides: list[float | None] = [side_px[k] for k in lost]
        if unplaced or not expected:
            sides.append(None)
        whole = _whole_frame(cfg, sides)
        by_id: dict[int, list[TagCorners]] = {}
        for t in detect_corners(gray, whole):
            if wanted(t) and t.tag_id not in found:
                by_id.setdefault(t.tag_id, []).append(t)
        for tag_id, cands in by_id.items():
            if tag_id in expected:
                pick = _nearest(cands, expected[tag_id])
            else:
                pick = max(cands, key=lambda t: t.decision_margin)
            if pick is not None:
                found[tag_id] = (pick, False, whole)

    out: list[TagDetection] = []
    for tag_id in sorted(found):
        corners, from_roi, used = found[tag_id]
        c_px = corners.corners_px
        if used.refine_corners:
            for _ in range(used.refine_passes):
                refined = refine_corners(gray, c_px, camera)
                if refined is None:
                    break
                c_px = refined
        s = sizes.get(tag_id) if sizes is not None else float(size_m)  # type: ignore[arg-type]
        if s is None:
            continue
        pose = tag_pose(c_px, s, camera)
        if pose is None:
            continue
        out.append(
            TagDetection(
                tag_id=tag_id,
                corners_px=c_px,
                T_cam_tag=pose[0],
                reprojection_error_px=pose[1],
                decision_margin=corners.decision_margin,
                size_m=s,
                from_roi=from_roi,
            )
        )
    return out


def expected_corners_px(camera: CameraModel, T_cam_tag: Array, size_m: float) -> Array:
    """(4, 2) pixels where a tag at ``T_cam_tag`` should appear (NaN rows behind the camera)."""
    return camera.project(transform_points(np.asarray(T_cam_tag), tag_corners_tag(size_m)))
