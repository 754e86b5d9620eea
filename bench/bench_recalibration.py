"""Recalibration: compute time of a 20-pose, 3-camera run and the whole run's robot time.

A full run on the simulated tabletop rig (wrist at 640x480, overhead 1920x1080 and side
1280x800 at their own sizes, the overhead bumped 5 mm / 0.3 degrees and the wrist mount slipped
4 mm): the sim robot moves with the default cobot limits (0.25 m/s, 60 deg/s) on a simulated
clock, so its motion, settle and capture waits take no wall time and are reported as robot
time. Compute time is what the run itself spends on the frames (``detail.compute_s``): ChArUco
and ee-tag detection, the rig solve (hand-eye, board in base, joint refinement) and validation.
Rendering the frames is the simulator's cost, not the run's, and is reported apart with the
database writes. Also a validation-only run (true rig): its robot time and compute.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from service.config import Settings, load_settings
from service.daemon import rig_record
from service.geometry import invert, rotation_angle_rad
from service.recalibration.manager import Recalibrations
from service.recalibration.simrig import make_sim_rig
from service.recalibration.validation_run import make_validator
from service.sim import bump_camera, slip_mount
from service.storage import Database, upgrade

ROOT = Path(__file__).resolve().parents[1]


def _run(n_poses: int, holdout: int, kind: str) -> dict[str, Any]:
    rig = load_settings(ROOT / "config" / "example.yaml", {}).rigs[0]
    perturb = (
        (
            bump_camera("overhead", 0.0, [0.004, -0.003, 0.0], np.radians([0.3, 0.0, 0.0])),
            slip_mount("wrist", 0.0, 1.0, [0.0, 0.004, 0.0], [0.0, 0.0, 0.0]),
        )
        if kind == "recalibration"
        else ()
    )
    sim = make_sim_rig(rig, n_poses=n_poses, holdout=holdout, perturbations=perturb, pose_seed=3)
    with tempfile.TemporaryDirectory() as tmp:
        db = Database(f"sqlite:///{tmp}/bench.db", clock=time.time)
        upgrade(db.engine)
        with db.write() as uow:
            uow.rigs.sync([rig_record(sim.rig)])
            v = uow.calibrations.create(sim.rig.id, cameras=sim.nominal)
            uow.calibrations.activate(sim.rig.id, v.id)
        mgr = Recalibrations(
            db=db,
            settings=Settings(rigs=[sim.rig]),
            collectors=sim.collectors,
            robots={sim.rig.id: sim.robot},
            clock=sim.clock,
            spawn=lambda work: work(),
            validator=make_validator(track=sim.track),
        )
        t0 = time.perf_counter()
        run = mgr.start(sim.rig.id, reason="bench", kind=kind)  # type: ignore[arg-type]
        wall_s = time.perf_counter() - t0
        with db.read() as uow:
            done = uow.recalibrations.get(sim.rig.id, run.id)
            active = uow.calibrations.active(sim.rig.id)
        db.dispose()
    worst_mm = worst_deg = float("nan")
    if kind == "recalibration" and active is not None:
        truth = {c.camera_id: c.T_parent_camera for c in sim.truth()}
        d = [invert(truth[c.camera_id]) @ c.T_parent_camera for c in active.cameras]
        worst_mm = max(float(np.linalg.norm(x[:3, 3])) * 1000 for x in d)
        worst_deg = max(float(np.degrees(rotation_angle_rad(np.eye(3), x[:3, :3]))) for x in d)
    return {
        "state": done.state,
        "compute_s": float(done.detail.get("compute_s", float("nan"))),
        "robot_s": float(done.detail.get("robot_time_s", float("nan"))),
        "wall_s": wall_s,
        "frames": sim.capture.frames_rendered,
        "worst_mm": worst_mm,
        "worst_deg": worst_deg,
    }


def run(quick: bool = False) -> list[dict[str, Any]]:
    n, holdout = (12, 3) if quick else (20, 5)
    r = _run(n, holdout, "recalibration")
    v = _run(12, 3, "validation")
    name = "recalibration"
    cams = "3 cameras (wrist 640x480, overhead 1920x1080, side 1280x800)"
    return [
        {"benchmark": name, "metric": f"recal_{n}_poses_compute", "value": round(r["compute_s"], 2),
         "unit": "s", "note": f"{cams}, run {r['state']}; detection + solve + validation; budget 30 s"},
        {"benchmark": name, "metric": f"recal_{n}_poses_robot_time", "value": round(r["robot_s"], 1),
         "unit": "s", "note": "simulated motion (0.25 m/s, 60 deg/s), 0.5 s settle, 3 frames at 10 Hz per pose; budget 900 s"},
        {"benchmark": name, "metric": f"recal_{n}_poses_render_and_rest", "value": round(r["wall_s"] - r["compute_s"], 1),
         "unit": "s", "note": f"wall time not counted as compute: rendering {r['frames']} frames, database writes"},
        {"benchmark": name, "metric": "recal_worst_translation_error", "value": round(r["worst_mm"], 3),
         "unit": "mm", "note": "largest camera mount error against the new truth"},
        {"benchmark": name, "metric": "recal_worst_rotation_error", "value": round(r["worst_deg"], 4),
         "unit": "deg", "note": "largest camera mount error against the new truth"},
        {"benchmark": name, "metric": "validation_robot_time", "value": round(v["robot_s"], 1),
         "unit": "s", "note": f"20 positions + fast motion, 3 frames per position; budget 300 s ({v['state']} on the true rig)"},
        {"benchmark": name, "metric": "validation_compute", "value": round(v["compute_s"], 2),
         "unit": "s", "note": "detection + checks"},
    ]  # fmt: skip
