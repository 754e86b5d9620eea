"""Render time of the synthetic rig: a 1280x720 and a 640x480 frame with the board and 4 tags.

Targets (issue 3): median <= 50 ms at 1280x720 and <= 15 ms at 640x480. The camera is the
tabletop overhead camera (rational model) looking at the board and the four 60 mm tags from
1.1 m, so all five targets are in view; the wrist-camera figure (board filling the view) is
reported too. Ray maps are computed before timing (once per camera, cached).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from service.sim import Scene, SimCamera, render_frame, scenario


def _median_ms(scene: Scene, camera_id: str, T_base_ee: np.ndarray, n: int) -> float:
    rng = np.random.default_rng(0)
    render_frame(scene, camera_id, T_base_ee, 0.0, rng)  # warm caches (rays, textures)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        render_frame(scene, camera_id, T_base_ee, 0.0, rng)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def run(quick: bool = False) -> list[dict[str, Any]]:
    n = 10 if quick else 40
    sc = scenario("tabletop")
    base = sc.scene
    T_home = sc.trajectory.pose(0.0)
    rows: list[dict[str, Any]] = []
    cases = [
        ("overhead", 1280, 720, 50.0),
        ("overhead", 640, 480, 15.0),
        ("wrist", 1280, 720, 50.0),
    ]
    for cam_id, w, h, target in cases:
        cam = base.camera(cam_id)
        scaled = SimCamera(
            camera_id=cam_id,
            model=cam.model.scaled(w, h),
            parent=cam.parent,
            T_parent_camera=cam.T_parent_camera,
        )
        scene = Scene(
            cameras=(scaled,),
            board=base.board,
            tags=base.tags,
            imaging=base.imaging,
            table_z_m=base.table_z_m,
            texture_seed=base.texture_seed,
        )
        ms = _median_ms(scene, cam_id, T_home, n)
        rows.append(
            {
                "benchmark": "render",
                "metric": f"{cam_id} {w}x{h} median",
                "value": round(ms, 2),
                "unit": "ms",
                "note": f"target <= {target:.0f} ms; board + 4 tags + table; {n} frames",
            }
        )
    return rows
