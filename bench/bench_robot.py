"""Robot motion and bridge figures.

- The simulated robot time of a 20-pose recalibration of the tabletop rig (the sim's pose set,
  90+ degrees of rotational diversity) at the default limits (0.25 m/s, 0.5 m/s^2, 60 deg/s,
  120 deg/s^2), alone and with a 0.5 s settle and 3 frames at 10 Hz per pose: what has to fit
  in 15 minutes.
- Wall time of one simulated move on a SimClock (no sleeping).
- Round trips to the real HTTP bridge (``calwatch sim robot-bridge`` in a subprocess): GET
  /state and a zero-length POST /move, as the http adapter sees them.
"""

from __future__ import annotations

import contextlib
import itertools
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from service.geometry import make_T, rvec_to_R
from service.robots import HttpRobot, MotionLimits, SimClock, SimRobot, move_duration_s
from service.sim import recalibration_poses
from service.sim.scenarios import (
    FRAME_RATE_HZ,
    T_BASE_BOARD,
    T_BASE_HOME,
    T_EE_WRIST,
    TABLETOP_BOARD,
    wrist_model,
)

ROOT = Path(__file__).resolve().parents[1]
SETTLE_S = 0.5
FRAMES_PER_POSE = 3


def _poses(n: int) -> list[np.ndarray]:
    w_m, h_m = TABLETOP_BOARD.size_m()
    # Board centre, z out of the printed face (the board frame's z points into the table).
    T_board_centre = make_T(rvec_to_R([np.pi, 0.0, 0.0]), [w_m / 2, h_m / 2, 0.0])
    return recalibration_poses(
        T_BASE_BOARD @ T_board_centre,
        T_EE_WRIST,
        wrist_model(),
        np.random.default_rng(1),
        n=n,
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _bridge_round_trips(n: int) -> tuple[float, float]:
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "sim", "robot-bridge", "--port", str(port)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        robot = HttpRobot(f"http://127.0.0.1:{port}", move_timeout_s=10.0)
        deadline = time.monotonic() + 30.0
        while True:
            try:
                here = robot.state()
                break
            except Exception:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=0.05)
        state_ms, move_ms = [], []
        for _ in range(n):
            t0 = time.perf_counter()
            robot.state()
            state_ms.append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            robot.move(here.T_base_ee)
            move_ms.append((time.perf_counter() - t0) * 1e3)
        robot.close()
        return statistics.median(state_ms), statistics.median(move_ms)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run(quick: bool = False) -> list[dict[str, Any]]:
    limits = MotionLimits()
    poses = _poses(20)
    path = [T_BASE_HOME, *poses, T_BASE_HOME]
    durations = [move_duration_s(a, b, limits) for a, b in itertools.pairwise(path)]
    motion_s = sum(durations)
    capture_s = len(poses) * (SETTLE_S + FRAMES_PER_POSE / FRAME_RATE_HZ)

    clock = SimClock()
    robot = SimRobot(clock=clock, T_base_ee=T_BASE_HOME)
    reps = 3 if quick else 20
    t0 = time.perf_counter()
    for _ in range(reps):
        for T in path[1:]:
            robot.move(T)
    move_us = (time.perf_counter() - t0) / (reps * (len(path) - 1)) * 1e6

    state_ms, move_ms = _bridge_round_trips(20 if quick else 200)
    name = "robot"
    return [
        {"benchmark": name, "metric": "recal_20_poses_motion", "value": round(motion_s, 1),
         "unit": "s", "note": f"simulated robot time, {len(durations)} moves, longest {max(durations):.1f} s"},
        {"benchmark": name, "metric": "recal_20_poses_motion_settle_capture",
         "value": round(motion_s + capture_s, 1), "unit": "s",
         "note": f"+ {SETTLE_S} s settle and {FRAMES_PER_POSE} frames at {FRAME_RATE_HZ:g} Hz per pose; budget 900 s"},
        {"benchmark": name, "metric": "sim_move_wall_time", "value": round(move_us, 1),
         "unit": "us", "note": "one SimRobot.move on a SimClock"},
        {"benchmark": name, "metric": "bridge_state_round_trip", "value": round(state_ms, 2),
         "unit": "ms", "note": "median GET /state over localhost"},
        {"benchmark": name, "metric": "bridge_move_round_trip", "value": round(move_ms, 2),
         "unit": "ms", "note": "median zero-length POST /move over localhost"},
    ]  # fmt: skip
