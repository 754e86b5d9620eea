"""The synthetic rig: render time, and how closely detectors find rendered corners.

Time (issue 3 targets: median <= 50 ms at 1280x720, <= 15 ms at 640x480, board + 4 tags):
- ``overhead``: the tabletop overhead camera (rational model, fixed) seeing the board, the four
  60 mm tags and the end-effector tag from 1.1 m; a fixed camera's background (backdrop and
  table) is cached after its first frame, so this is the steady state;
- ``wrist``: the wrist camera (pinhole) along the recording motion, a new pose every frame
  (the table is re-rendered each time), board in view.
Ray maps are computed before timing (once per camera, about a second at 1280x720).

Accuracy (1280x720, default imaging: blur 0.6 px, noise, vignetting) for each camera model:
- ChArUco corners of ``cv2.aruco.CharucoDetector`` against the projected truth (px), board at
  0.4-0.6 m, at supersample 1 (the default) and 2;
- a 60 mm tag at 1 m (tilt <= 30 degrees, anywhere in the central 600x320 px): corner error
  and IPPE_SQUARE translation error for pupil-apriltags corners shifted by -0.5 px
  (``vision.apriltag.detect_corners``) and for the edge-refined corners (``refine_corners``).
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np

from service.geometry import invert, make_T, rvec_to_R
from service.sim import (
    Imaging,
    Scene,
    SimBoard,
    SimCamera,
    SimTag,
    board_corners_px,
    look_at,
    render_frame,
    scenario,
    tag_corners_px,
)
from service.sim.scenarios import TABLETOP_BOARD, overhead_model, side_model, wrist_model
from service.vision.camera import CameraModel

_MODELS = {"pinhole": wrist_model, "rational": overhead_model, "fisheye": side_model}
_T_BASE_BOARD = make_T(rvec_to_R([np.pi, 0.0, 0.0]), [0.36, 0.10, 0.0])
_BOARD_CENTRE = np.array([0.36 + 4 * 0.0345, 0.10 - 3 * 0.0345, 0.0])


def _row(metric: str, value: float, unit: str, note: str) -> dict[str, Any]:
    return {
        "benchmark": "render",
        "metric": metric,
        "value": round(value, 4),
        "unit": unit,
        "note": note,
    }


def _scaled_scene(base: Scene, cam_id: str, w: int, h: int) -> Scene:
    cam = base.camera(cam_id)
    scaled = SimCamera(
        camera_id=cam_id,
        model=cam.model.scaled(w, h),
        parent=cam.parent,
        T_parent_camera=cam.T_parent_camera,
    )
    return Scene(
        cameras=(scaled,),
        board=base.board,
        tags=base.tags,
        imaging=base.imaging,
        table_z_m=base.table_z_m,
        texture_seed=base.texture_seed,
    )


def _timing(n: int) -> list[dict[str, Any]]:
    sc = scenario("tabletop", duration_s=60.0)
    rows = []
    cases = [
        ("overhead", 1280, 720, 50.0),
        ("overhead", 640, 480, 15.0),
        ("wrist", 1280, 720, 50.0),
        ("wrist", 640, 480, 15.0),
    ]
    for cam_id, w, h, target in cases:
        scene = _scaled_scene(sc.scene, cam_id, w, h)
        rng = np.random.default_rng(0)
        times_s = np.linspace(0.0, 50.0, n + 1)
        render_frame(scene, cam_id, sc.trajectory.pose(times_s[0]), 0.0, rng)  # rays, textures
        ms = []
        for t in times_s[1:]:
            T = sc.trajectory.pose(t)
            t0 = time.perf_counter()
            render_frame(scene, cam_id, T, t, rng)
            ms.append((time.perf_counter() - t0) * 1e3)
        what = "fixed camera, background cached" if cam_id == "overhead" else "moving camera"
        rows.append(
            _row(
                f"{cam_id} {w}x{h} median",
                float(np.median(ms)),
                "ms",
                f"target <= {target:.0f} ms; {what}; {n} frames",
            )
        )
    return rows


def _charuco(model: CameraModel, n: int, supersample: int) -> tuple[float, float, int]:
    rng = np.random.default_rng(3)
    detector = cv2.aruco.CharucoDetector(TABLETOP_BOARD.cv_board())
    board = SimBoard(spec=TABLETOP_BOARD, parent="base", T_parent_board=_T_BASE_BOARD)
    errs: list[float] = []
    for _ in range(n):
        d = rng.uniform(0.4, 0.6)
        off = rng.uniform(-0.3, 0.3, 2) * d
        T = look_at(_BOARD_CENTRE + np.array([off[0], off[1], d]), _BOARD_CENTRE, up=(1, 0, 0))
        T = T @ make_T(rvec_to_R([0, 0, rng.uniform(-0.5, 0.5)]), np.zeros(3))
        cam = SimCamera(camera_id="cam", model=model, parent="base", T_parent_camera=T)
        scene = Scene(cameras=(cam,), board=board, imaging=Imaging(supersample=supersample))
        img = render_frame(scene, "cam", np.eye(4), 0.0, rng)
        corners, ids, _, _ = detector.detectBoard(img)
        if ids is None:
            continue
        tid, tpx = board_corners_px(scene, "cam", np.eye(4), 0.0)
        truth = dict(zip(tid.tolist(), tpx, strict=True))
        errs += [
            float(np.linalg.norm(p - truth[i]))
            for i, p in zip(ids.ravel(), corners.reshape(-1, 2), strict=True)
            if i in truth
        ]
    e = np.array(errs)
    return float(np.median(e)), float(np.percentile(e, 95)), len(e)


def _tags(model: CameraModel, n: int) -> dict[str, list[float]]:
    from service.vision.apriltag import DetectorConfig, detect_corners, refine_corners, tag_pose

    rng = np.random.default_rng(11)
    out: dict[str, list[float]] = {
        "raw_px": [],
        "ref_px": [],
        "raw_mm": [],
        "ref_mm": [],
        "missed": [],
    }
    for _ in range(n):
        px = np.array([model.cx + rng.uniform(-300, 300), model.cy + rng.uniform(-160, 160)])
        ray = np.append(model.normalize(px[None])[0], 1.0)
        axis = np.append(rng.normal(size=2), 0.0)
        tilt = rng.uniform(0, np.deg2rad(30)) * axis / np.linalg.norm(axis)
        R = (
            rvec_to_R(tilt)
            @ rvec_to_R([np.pi, 0, 0])
            @ rvec_to_R([0, 0, rng.uniform(-np.pi, np.pi)])
        )
        T_cam_tag = make_T(R, ray * 1.0)
        cam = SimCamera(
            camera_id="cam", model=model, parent="base", T_parent_camera=invert(T_cam_tag)
        )
        scene = Scene(
            cameras=(cam,),
            tags=(SimTag(tag_id=7, size_m=0.06, parent="base", T_parent_tag=np.eye(4)),),
        )
        img = render_frame(scene, "cam", np.eye(4), 0.0, rng)
        truth = tag_corners_px(scene, "cam", np.eye(4), 0.0)[7]
        found = [t for t in detect_corners(img, DetectorConfig(quad_decimate=1.0)) if t.tag_id == 7]
        if not found:
            out["missed"].append(1.0)
            continue
        raw = found[0].corners_px
        ref = refine_corners(img, raw, model)
        for key, c in (("raw", raw), ("ref", ref)):
            if c is None:
                continue
            out[f"{key}_px"] += list(np.linalg.norm(c - truth, axis=1))
            pose = tag_pose(c, 0.06, model)
            if pose is not None:
                out[f"{key}_mm"].append(
                    1e3 * float(np.linalg.norm(pose[0][:3, 3] - T_cam_tag[:3, 3]))
                )
    return out


def run(quick: bool = False) -> list[dict[str, Any]]:
    rows = _timing(10 if quick else 40)
    n_board, n_tag = (4, 8) if quick else (20, 40)
    for name, make in _MODELS.items():
        model = make()
        for ss in (1, 2):
            med, p95, count = _charuco(model, n_board, ss)
            note = f"{count} corners, {n_board} views at 0.4-0.6 m; target median 0.1, p95 0.3"
            rows.append(_row(f"{name} charuco corner err median (ss={ss})", med, "px", note))
            rows.append(_row(f"{name} charuco corner err p95 (ss={ss})", p95, "px", note))
        t = _tags(model, n_tag)
        note = f"60 mm tag at 1 m, {n_tag} views, {int(sum(t['missed']))} missed"
        for key, label in (("raw", "pupil -0.5 px"), ("ref", "edge-refined")):
            rows.append(
                _row(
                    f"{name} tag corner err median ({label})",
                    float(np.median(t[f"{key}_px"])),
                    "px",
                    note,
                )
            )
            rows.append(
                _row(
                    f"{name} tag IPPE pose err median ({label})",
                    float(np.median(t[f"{key}_mm"])),
                    "mm",
                    note,
                )
            )
            rows.append(
                _row(
                    f"{name} tag IPPE pose err p95 ({label})",
                    float(np.percentile(t[f"{key}_mm"], 95)),
                    "mm",
                    note,
                )
            )
    return rows
