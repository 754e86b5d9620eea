"""Fixed-camera drift detection rate against the size of a camera bump (issue 5, acceptance 1).

Rig: a 640x480 fixed camera (fx 700 px) 0.81 m from four 60 mm tags on a 0.2 m square; its
references come from one clean episode. Each seeded episode renders 3 frames through service.sim,
detects them with vision.apriltag (predicted regions), and runs
``monitoring.fixed_tag_drift`` against the 2 mm threshold. A bump is a step of the camera's
mount applied before the episode: a translation of the given size in a random direction, or a
rotation about a random axis in the image plane (pan/tilt) whose angle moves the tag cluster's
centre by the given size. Printed: the share of episodes flagged per size and kind, and for
untouched episodes (the false-alarm rate).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.geometry import make_T
from service.monitoring import (
    FrameTags,
    camera_motion,
    establish_camera_references,
    fixed_tag_drift,
)
from service.sim import Scene, SimCamera, SimTag, bump_camera, look_at, render_frame
from service.vision.apriltag import DetectorConfig, detect_tags, expected_corners_px
from service.vision.camera import CameraModel

SIZE_M = 0.06
THRESHOLD_MM = 2.0
FRAMES = 3
SHIFTS_MM = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
CENTRE = np.array([0.55, 0.0, 0.0])


class _Cal:
    """The pinned calibration of the fixed camera (what monitors read of one)."""

    def __init__(self, model: CameraModel, T_base_cam: np.ndarray) -> None:
        self.camera_id = "fixed"
        self.intrinsics = model
        self.parent = "base"
        self.T_parent_camera = T_base_cam


class _Ref:
    def __init__(self, tag_id: int, T_base_tag: np.ndarray) -> None:
        self.tag_id = tag_id
        self.camera_id: str | None = "fixed"
        self.T_base_tag = T_base_tag


def _rig() -> tuple[Scene, _Cal]:
    K = np.array([[700.0, 0, 319.5], [0, 700.0, 239.5], [0, 0, 1]])
    model = CameraModel(
        model="pinhole", width=640, height=480, K=K, dist=np.array([0.01, 0, 0, 0, 0])
    )
    T_base_cam = look_at([0.55, -0.6, 0.55], CENTRE)
    tags = tuple(
        SimTag(
            tag_id=i,
            size_m=SIZE_M,
            parent="base",
            T_parent_tag=make_T(
                np.eye(3), CENTRE + np.array([0.1 * (i % 2 * 2 - 1), 0.1 * (i // 2 * 2 - 1), 0])
            ),
        )
        for i in range(4)
    )
    sc = Scene(
        cameras=(
            SimCamera(camera_id="fixed", model=model, parent="base", T_parent_camera=T_base_cam),
        ),
        tags=tags,
        table_z_m=None,
    )
    return sc, _Cal(model, T_base_cam)


def _episode(sc: Scene, cal: _Cal, seed: int) -> list[FrameTags]:
    rng = np.random.default_rng(seed)
    T_cam_base = np.linalg.inv(cal.T_parent_camera)
    expected = {
        t.tag_id: expected_corners_px(cal.intrinsics, T_cam_base @ t.T_parent_tag, SIZE_M)
        for t in sc.tags
    }
    out = []
    for k in range(FRAMES):
        img = render_frame(sc, "fixed", np.eye(4), 0.2 * k, rng)
        dets = detect_tags(
            img, cal.intrinsics, size_m=SIZE_M, cfg=DetectorConfig(), expected_px=expected
        )
        out.append(FrameTags(camera_id="fixed", timestamp_s=0.2 * k, detections=tuple(dets)))
    return out


def _bump(kind: str, size_mm: float, rng: np.random.Generator, cal: _Cal) -> Any:
    if kind == "translation":
        d = rng.normal(size=3)
        return bump_camera("fixed", -1.0, size_mm / 1000.0 * d / np.linalg.norm(d), [0, 0, 0])
    dist = float(np.linalg.norm(cal.T_parent_camera[:3, 3] - CENTRE))
    a = rng.uniform(0, 2 * np.pi)
    axis = np.array([np.cos(a), np.sin(a), 0.0])  # in the camera frame: pan/tilt
    return bump_camera("fixed", -1.0, [0, 0, 0], axis * size_mm / 1000.0 / dist)


def run(quick: bool = False) -> list[dict[str, Any]]:
    n = 10 if quick else 100
    sc, cal = _rig()
    refs = [
        _Ref(r.tag_id, r.T_base_tag)
        for r in establish_camera_references(cal, _episode(sc, cal, 99_999))
    ]
    rows: list[dict[str, Any]] = []

    def rate(kind: str, size_mm: float) -> tuple[float, float, str]:
        rng = np.random.default_rng(int(size_mm * 1000) + (0 if kind == "translation" else 7))
        flagged, values, shifts, rots = 0, [], [], []
        for e in range(n):
            s = sc if size_mm == 0 else sc.with_perturbations(_bump(kind, size_mm, rng, cal))
            frames = _episode(s, cal, 10_000 * int(size_mm * 10) + e)
            m = fixed_tag_drift(cal, frames, refs, threshold_mm=THRESHOLD_MM)
            sh, ro = camera_motion(
                cal, frames, refs, shift_threshold_mm=None, rotation_threshold_deg=None
            )
            flagged += m.flagged
            values.append(np.nan if m.value is None else m.value)
            shifts.append(np.nan if sh.value is None else sh.value)
            rots.append(np.nan if ro.value is None else ro.value)
        motion = (
            f"camera_shift {np.nanmedian(shifts):.2f} mm, "
            f"camera_rotation {np.nanmedian(rots):.3f} deg"
        )
        return flagged / n, float(np.nanmedian(values)), motion

    r0, v0, m0 = rate("translation", 0.0)
    rows.append(
        {
            "benchmark": "drift",
            "metric": "untouched_flag_rate",
            "value": r0,
            "unit": "",
            "note": f"{n} episodes; median drift {v0:.2f} mm, {m0}; target <= 0.01",
        }
    )
    for kind in ("translation", "rotation"):
        for size in SHIFTS_MM:
            r, v, mo = rate(kind, size)
            target = "; target >= 0.99" if size == 2.5 else ""
            rows.append(
                {
                    "benchmark": "drift",
                    "metric": f"{kind}_{size:g}mm_flag_rate",
                    "value": r,
                    "unit": "",
                    "note": f"{n} episodes; median drift {v:.2f} mm, {mo}{target}",
                }
            )
    return rows
