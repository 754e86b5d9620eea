"""Fixed-AprilTag detection, side by side on the same rendered frames (issue 5, acceptance 5).

Frames: 1280x720 pinhole (fx 1000 px), a fixed camera 1.0 m from six 60 mm tag36h11 tags lying
on the textured table (3x2 grid, 0.12 m apart, random yaw), viewed 45-65 degrees from the table
normal, default imaging of service.sim (blur 0.6 px, read and shot noise, vignetting). Each
frame has its own camera pose and noise seed.

Detectors, each on every frame:
- ``calwatch_whole``: ``vision.apriltag.detect_tags`` on the whole frame with the detection
  settings the daemon ships (``detection_settings`` of a rig with no ``detection`` key: a search
  with no expected size takes ``min_tag_px``'s, i.e. AprilTag 3 at quad_decimate 2 with its
  edge refinement), -0.5 px convention fix, edge-line corner refinement, IPPE_SQUARE pose;
- ``calwatch_roi``: the same with the tags' expected corners (the fixed camera's case: padded
  crops first, with the settings for each tag's expected size, whole frame only for a tag not
  found);
- ``calwatch_roi_old_d2``: the same with the fixed settings the daemon had before
  (``DetectorConfig()``: decimate 2 and AprilTag's edge refinement for every tag);
- ``aruco`` and ``aruco_subpix``: OpenCV's ``ArucoDetector(DICT_APRILTAG_36h11)`` with no and
  with sub-pixel corner refinement;
- ``pupil_d1`` / ``pupil_d2``: pupil-apriltags at quad_decimate 1 / 2, its corners shifted by
  -0.5 px (raw corners would add the 0.5 px offset to every figure).
Figures: median time per frame (ms), recall (tags decoded within 4 px of the truth / tags
fully in view), median and p95 corner error (px), median translation error of each tag's
IPPE_SQUARE pose (mm; 60 mm tags at about 1 m), all through the same PnP; and the pose noise
(3-D RMS scatter over noise seeds) of one 60 mm tag at 1 m.
Small tags (bench/small_tags.py, 12 rendered frames per size): recall and median corner error
of the shipped settings and of the fixed ones the daemon had before (decimate 2, AprilTag's
edge refinement), each tag searched in its predicted region.
Real photos: of the 47 reference tags in ``shared/data/real/apriltag_nasa_swarmathon``, how
many each detector finds (a detection whose four corners all lie within 1 px of a reference's).
``calwatch_daemon`` is the daemon's own detection path (bench/nasa_photos.py: decode_gray,
``detect_frame_tags`` with the settings it builds from the config, each tag expected at its
reference) with the shipped defaults, ``calwatch_daemon_old_settings`` the same path with
``detection: {decimate: 2, refine_edges: true}``; ``calwatch_whole_frame*`` what a whole-frame
search with no expected size decodes, at the default ``min_tag_px`` and at 12 px.
Timings share a 2-core machine with other work: read them as ratios from one run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
import pupil_apriltags

from bench import nasa_photos, small_tags
from service.daemon.tag_detection import detection_settings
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
    DetectionSettings,
    DetectorConfig,
    detect_tags,
    expected_corners_px,
    tag_pose,
)
from service.vision.camera import CameraModel

SIZE_M = 0.06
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
    cpu: list[float] | None = None,
) -> list[dict[str, Any]]:
    e = np.concatenate(errs) if errs else np.array([np.nan])
    b = "detection"
    cpu_rows = [
        {
            "benchmark": b,
            "metric": f"{name}_cpu_per_frame",
            "value": 1000 * float(np.median(cpu)),
            "unit": "ms",
            "note": "the calling thread's CPU time (less affected by a busy machine)",
        }
    ]
    return [
        *(cpu_rows if cpu else []),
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


def _shipped() -> DetectionSettings:
    """What the daemon builds for a camera whose rig config has no ``detection`` key."""
    return detection_settings(nasa_photos.rig(), nasa_photos.CAMERA_ID)


def _nasa_row(name: str, found: int, total: int, note: str = "") -> dict[str, Any]:
    return {
        "benchmark": "detection",
        "metric": f"nasa_{name}_found",
        "value": found,
        "unit": "tags",
        "note": f"of {total} reference tags (target >= 46){note}",
    }


def _nasa() -> list[dict[str, Any]]:
    if not nasa_photos.photos():
        return []
    found, total, dists = nasa_photos.daemon_found()
    rows = [
        _nasa_row(
            "calwatch_daemon",
            found,
            total,
            f"; corners {np.median(dists):.2f} px median from upstream's (max {max(dists):.2f})",
        )
    ]
    old = nasa_photos.daemon_found({"decimate": 2, "refine_edges": True})
    rows.append(_nasa_row("calwatch_daemon_old_settings", old[0], old[1]))
    for name, det in (
        ("calwatch_whole_frame", None),
        ("calwatch_whole_frame_min12", {"min_tag_px": 12}),
    ):
        rows.append(_nasa_row(name, *nasa_photos.whole_frame_found(det)))
    pupil = pupil_apriltags.Detector(families="tag36h11", quad_decimate=1.0, refine_edges=0)
    aruco = _aruco(cv2.aruco.CORNER_REFINE_APRILTAG)  # as the data set's README measured
    others: dict[str, Callable[[np.ndarray], list[np.ndarray]]] = {
        "pupil_d1": lambda g: [
            np.asarray(d.corners, float) - APRILTAG_PIXEL_OFFSET_PX for d in pupil.detect(g)
        ],
        "aruco_apriltag_refine": lambda g: list(aruco(g).values()),
    }
    for name, det in others.items():
        found = total = 0
        for jpg, refs in nasa_photos.photos():
            got = det(cv2.imread(str(jpg), cv2.IMREAD_GRAYSCALE))
            for _, ref in refs:
                total += 1
                found += any(nasa_photos.matches(c, ref) for c in got)
        rows.append(_nasa_row(name, found, total))
    return rows


def _small_tags(n: int) -> list[dict[str, Any]]:
    cam = small_tags.camera()
    rows = []
    for side in (16.0, 20.0, 24.0):
        frames = small_tags.frames(side, n)
        for name, cfg in (("calwatch_auto", _shipped()), ("calwatch_old_d2", DetectorConfig())):
            found, errs = 0, []
            for img, truth, expected in frames:
                dets = detect_tags(
                    img,
                    cam,
                    size_m=small_tags.SIZE_M,
                    cfg=cfg,
                    expected_px={small_tags.TAG_ID: expected},
                )
                if dets:
                    e = np.linalg.norm(dets[0].corners_px - truth, axis=1)
                    if e.max() < 2.0:
                        found += 1
                        errs.append(float(np.median(e)))
            rows += [
                {
                    "benchmark": "detection",
                    "metric": f"small{side:.0f}px_{name}_recall",
                    "value": found / n,
                    "unit": "",
                    "note": f"{found}/{n} rendered tags of {side:.0f} px, predicted regions",
                },
                {
                    "benchmark": "detection",
                    "metric": f"small{side:.0f}px_{name}_corner_error_median",
                    "value": float(np.median(errs)) if errs else float("nan"),
                    "unit": "px",
                    "note": "of the tags found",
                },
            ]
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
        for d in detect_tags(img, cam, size_m=SIZE_M, cfg=_shipped(), expected_px=expected):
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
    cfg = _shipped()

    # expected corners are computed outside the timed call (the service has them per camera)
    plain: dict[str, Callable[[np.ndarray], Corners]] = {
        "aruco": _aruco(cv2.aruco.CORNER_REFINE_NONE),
        "aruco_subpix": _aruco(cv2.aruco.CORNER_REFINE_SUBPIX),
        "pupil_d1": _pupil(1.0),
        "pupil_d2": _pupil(2.0),
    }
    rows: list[dict[str, Any]] = []
    for name in ("calwatch_whole", "calwatch_roi", "calwatch_roi_old_d2", *plain):
        times, errs, t_err, cpu = [], [], [], []
        found = total = 0
        for img, truth, poses, sc in frames:
            if name.startswith("calwatch"):
                expected = None
                if "roi" in name:
                    expected = {
                        t.tag_id: expected_corners_px(cam, poses[t.tag_id], SIZE_M) for t in sc.tags
                    }
                t0, c0 = time.perf_counter(), time.thread_time()
                got = {
                    d.tag_id: d.corners_px
                    for d in detect_tags(
                        img,
                        cam,
                        size_m=SIZE_M,
                        cfg=DetectorConfig() if name.endswith("old_d2") else cfg,
                        expected_px=expected,
                    )
                }
                times.append(time.perf_counter() - t0)
                cpu.append(time.thread_time() - c0)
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
        rows += _rows(name, times, errs, t_err, found, total, cpu)

    rows += _pose_noise(8 if quick else 40)
    rows += _small_tags(6 if quick else 12)
    rows += _nasa()
    return rows
