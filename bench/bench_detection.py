"""Fixed-AprilTag detection, side by side on the same rendered frames (issue 5, acceptance 5).

Frames: 1280x720 pinhole (fx 1000 px), a fixed camera 1.0 m from six 60 mm tag36h11 tags lying
on the textured table (3x2 grid, 0.12 m apart, random yaw), viewed 45-65 degrees from the table
normal, default imaging of service.sim (blur 0.6 px, read and shot noise, vignetting). Each
frame has its own camera pose and noise seed.

Detectors, each on every frame:
- ``calwatch_whole``: ``vision.apriltag.detect_tags`` on the whole frame (AprilTag 3 at
  quad_decimate 2, -0.5 px convention fix, edge-line corner refinement, IPPE_SQUARE pose);
- ``calwatch_roi``: the same with the tags' expected corners (the fixed camera's case: padded
  crops first, whole frame only for a tag not found);
- ``aruco`` and ``aruco_subpix``: OpenCV's ``ArucoDetector(DICT_APRILTAG_36h11)`` with no and
  with sub-pixel corner refinement;
- ``pupil_d1`` / ``pupil_d2``: pupil-apriltags at quad_decimate 1 / 2, its corners shifted by
  -0.5 px (raw corners would add the 0.5 px offset to every figure).
Figures: median time per frame (ms), recall (tags decoded within 4 px of the truth / tags
fully in view), median and p95 corner error (px), median translation error of each tag's
IPPE_SQUARE pose (mm; 60 mm tags at about 1 m), all through the same PnP; and the pose noise
(3-D RMS scatter over noise seeds) of one 60 mm tag at 1 m.
Real photos: of the 47 reference tags in ``shared/data/real/apriltag_nasa_swarmathon``, how
many each detector finds (a detection whose four corners all lie within 1 px of a reference's).
Timings share a 2-core machine with other work: read them as ratios from one run.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pupil_apriltags

from service.geometry import make_T, rvec_to_R
from service.sim import (
    Scene,
    SimCamera,
    SimTag,
    T_camera_tag,
    look_at,
    render_frame,
    tag_corners_px,
)
from service.vision.apriltag import (
    APRILTAG_PIXEL_OFFSET_PX,
    DetectorConfig,
    detect_corners,
    detect_tags,
    expected_corners_px,
    tag_pose,
)
from service.vision.camera import CameraModel

SIZE_M = 0.06
NASA = (
    Path(__file__).resolve().parents[1]
    / ".."
    / "shared"
    / "data"
    / "real"
    / "apriltag_nasa_swarmathon"
)
Corners = dict[int, np.ndarray]


def _camera() -> CameraModel:
    K = np.array([[1000.0, 0, 639.5], [0, 1000.0, 359.5], [0, 0, 1]])
    return CameraModel(model="pinhole", width=1280, height=720, K=K, dist=np.zeros(5))


def _frame(seed: int, cam: CameraModel) -> tuple[np.ndarray, Corners, dict[int, np.ndarray], Scene]:
    rng = np.random.default_rng(seed)
    tags = tuple(
        SimTag(
            tag_id=i,
            size_m=SIZE_M,
            parent="base",
            T_parent_tag=make_T(
                rvec_to_R([0, 0, rng.uniform(-np.pi, np.pi)]),
                [0.12 * (i % 3 - 1), 0.12 * (i // 3 - 0.5), 0.0],
            ),
        )
        for i in range(6)
    )
    tilt = np.radians(rng.uniform(45, 65))
    az = rng.uniform(-np.pi, np.pi)
    eye = 1.0 * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    T_base_cam = look_at(eye, rng.uniform(-0.03, 0.03, 3) * [1, 1, 0])
    sc = Scene(
        cameras=(SimCamera(camera_id="c", model=cam, parent="base", T_parent_camera=T_base_cam),),
        tags=tags,
        texture_seed=seed,
    )
    img = render_frame(sc, "c", np.eye(4), 0.0, rng)
    truth = tag_corners_px(sc, "c", np.eye(4), 0.0, margin_px=2.0)
    poses = {t.tag_id: T_camera_tag(sc, "c", t.tag_id, np.eye(4), 0.0) for t in tags}
    return img, truth, poses, sc


def _aruco(refine: int) -> Callable[[np.ndarray], Corners]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = refine
    det = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), params
    )

    def run(img: np.ndarray) -> Corners:
        corners, ids, _ = det.detectMarkers(img)
        if ids is None:
            return {}
        return {
            int(i): c.reshape(4, 2).astype(np.float64)
            for i, c in zip(ids.reshape(-1), corners, strict=True)
        }

    return run


def _pupil(decimate: float) -> Callable[[np.ndarray], Corners]:
    det = pupil_apriltags.Detector(families="tag36h11", quad_decimate=decimate, refine_edges=1)

    def run(img: np.ndarray) -> Corners:
        out = {}
        for d in det.detect(img):
            c = np.asarray(d.corners, dtype=np.float64)[[1, 0, 3, 2]] - APRILTAG_PIXEL_OFFSET_PX
            out[int(d.tag_id)] = c
        return out

    return run


def _rows(
    name: str,
    times: list[float],
    errs: list[np.ndarray],
    t_err: list[float],
    found: int,
    total: int,
) -> list[dict[str, Any]]:
    e = np.concatenate(errs) if errs else np.array([np.nan])
    b = "detection"
    return [
        {
            "benchmark": b,
            "metric": f"{name}_time_per_frame",
            "value": 1000 * float(np.median(times)),
            "unit": "ms",
            "note": "1280x720, 6 tags; machine shared (2 cores, busy)",
        },
        {
            "benchmark": b,
            "metric": f"{name}_recall",
            "value": found / max(total, 1),
            "unit": "",
            "note": f"{found}/{total} tags in view",
        },
        {
            "benchmark": b,
            "metric": f"{name}_corner_error_median",
            "value": float(np.median(e)),
            "unit": "px",
            "note": "target <= 0.1",
        },
        {
            "benchmark": b,
            "metric": f"{name}_corner_error_p95",
            "value": float(np.percentile(e, 95)),
            "unit": "px",
            "note": "",
        },
        {
            "benchmark": b,
            "metric": f"{name}_pose_error_median",
            "value": float(np.median(t_err)) if t_err else float("nan"),
            "unit": "mm",
            "note": "60 mm tag at ~1 m, IPPE_SQUARE; target <= 0.5",
        },
    ]


def _nasa_reference(txt: Path) -> list[np.ndarray]:
    refs = []
    for line in txt.read_text().splitlines():
        nums = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", line)]
        refs.append(np.array(nums[1:9]).reshape(4, 2) - APRILTAG_PIXEL_OFFSET_PX)
    return refs


def _nasa(detectors: dict[str, Callable[[np.ndarray], list[np.ndarray]]]) -> list[dict[str, Any]]:
    rows = []
    images = sorted(NASA.glob("*.jpg"))
    for name, det in detectors.items():
        found = total = 0
        for jpg in images:
            gray = cv2.imread(str(jpg), cv2.IMREAD_GRAYSCALE)
            got = det(gray)
            for ref in _nasa_reference(jpg.with_suffix(".txt")):
                total += 1
                found += any(
                    np.max(np.min(np.linalg.norm(c[:, None] - ref[None], axis=2), axis=1)) < 1.0
                    for c in got
                )
        rows.append(
            {
                "benchmark": "detection",
                "metric": f"nasa_{name}_found",
                "value": found,
                "unit": "tags",
                "note": f"of {total} reference tags (target >= 46)",
            }
        )
    return rows


def _pose_noise(n: int) -> list[dict[str, Any]]:
    """Repeatability: one 60 mm tag at 1.0 m (tilted 30 degrees), ``n`` noise seeds."""
    cam = _camera()
    T = make_T(rvec_to_R([np.pi, 0, 0]) @ rvec_to_R([0.52, 0.1, 0.4]), [0.05, -0.03, 1.0])
    tag = SimTag(tag_id=5, size_m=SIZE_M, parent="base", T_parent_tag=T)
    sc = Scene(
        cameras=(SimCamera(camera_id="c", model=cam, parent="base", T_parent_camera=np.eye(4)),),
        tags=(tag,),
        table_z_m=None,
    )
    expected = {5: expected_corners_px(cam, T, SIZE_M)}
    pupil = _pupil(2.0)
    ts: dict[str, list[np.ndarray]] = {"calwatch_roi": [], "pupil_d2": []}
    for seed in range(n):
        img = render_frame(sc, "c", np.eye(4), 0.0, np.random.default_rng(seed))
        for d in detect_tags(img, cam, size_m=SIZE_M, expected_px=expected):
            ts["calwatch_roi"].append(d.T_cam_tag[:3, 3])
        c = pupil(img).get(5)
        pose = None if c is None else tag_pose(c, SIZE_M, cam)
        if pose is not None:
            ts["pupil_d2"].append(pose[0][:3, 3])
    rows = []
    for name, t in ts.items():
        a = np.asarray(t)
        rms = 1000 * float(np.sqrt(np.mean(np.sum((a - a.mean(axis=0)) ** 2, axis=1))))
        rows.append(
            {
                "benchmark": "detection",
                "metric": f"{name}_pose_noise_rms",
                "value": rms,
                "unit": "mm",
                "note": f"60 mm tag at 1 m, {len(a)} noise seeds, 3-D RMS about the mean; target <= 0.5",
            }
        )
    return rows


def run(quick: bool = False) -> list[dict[str, Any]]:
    cam = _camera()
    n = 6 if quick else 30
    frames = [_frame(1000 + s, cam) for s in range(n)]
    cfg = DetectorConfig()

    # expected corners are computed outside the timed call (the service has them per camera)
    plain: dict[str, Callable[[np.ndarray], Corners]] = {
        "aruco": _aruco(cv2.aruco.CORNER_REFINE_NONE),
        "aruco_subpix": _aruco(cv2.aruco.CORNER_REFINE_SUBPIX),
        "pupil_d1": _pupil(1.0),
        "pupil_d2": _pupil(2.0),
    }
    rows: list[dict[str, Any]] = []
    for name in ("calwatch_whole", "calwatch_roi", *plain):
        times, errs, t_err = [], [], []
        found = total = 0
        for img, truth, poses, sc in frames:
            if name.startswith("calwatch"):
                expected = None
                if name == "calwatch_roi":
                    expected = {
                        t.tag_id: expected_corners_px(cam, poses[t.tag_id], SIZE_M) for t in sc.tags
                    }
                t0 = time.perf_counter()
                got = {
                    d.tag_id: d.corners_px
                    for d in detect_tags(img, cam, size_m=SIZE_M, cfg=cfg, expected_px=expected)
                }
                times.append(time.perf_counter() - t0)
            else:
                t0 = time.perf_counter()
                got = plain[name](img)
                times.append(time.perf_counter() - t0)
            for tag_id, c_true in truth.items():
                total += 1
                c = got.get(tag_id)
                if c is None:
                    continue
                e = np.linalg.norm(c - c_true, axis=1)
                if e.max() > 4.0:
                    continue
                found += 1
                errs.append(e)
                pose = tag_pose(c, SIZE_M, cam)
                if pose is not None:
                    t_err.append(
                        1000 * float(np.linalg.norm(pose[0][:3, 3] - poses[tag_id][:3, 3]))
                    )
        rows += _rows(name, times, errs, t_err, found, total)

    rows += _pose_noise(8 if quick else 40)
    nasa_cfg = DetectorConfig(quad_decimate=1.0, refine_edges=False)
    pupil_nasa = pupil_apriltags.Detector(families="tag36h11", quad_decimate=1.0, refine_edges=0)
    aruco_nasa = _aruco(cv2.aruco.CORNER_REFINE_APRILTAG)  # as the data set's README measured
    rows += _nasa(
        {
            "calwatch_decimate1": lambda g: [d.corners_px for d in detect_corners(g, nasa_cfg)],
            "pupil_d1": lambda g: [
                np.asarray(d.corners, float) - APRILTAG_PIXEL_OFFSET_PX
                for d in pupil_nasa.detect(g)
            ],
            "aruco_apriltag_refine": lambda g: list(aruco_nasa(g).values()),
        }
    )
    return rows
