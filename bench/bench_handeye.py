"""Hand-eye accuracy: every OpenCV closed-form method against the reprojection refinement.

Rendered rigs (640x360 views of the tabletop board, 15 poses, tilt up to 40 deg, roll +-60),
ChArUco detections plus 0.2 px iid corner noise per axis, robot poses exact (the refinement is
told so). Setups: eye-in-hand (X = T_ee_camera), eye-to-hand (X = T_base_camera), and
robot-world (the eye-in-hand rig, scoring both X and the board's pose in the base frame Z).
A sensitivity row adds 0.1 mm / 0.01 deg robot pose noise (the refinement models it).
Reported per method: median and 95th percentile of the translation (mm) and rotation (deg)
error over seeds; for the refinement also the ratio of the RMS error to its own predicted
1-sigma (1.0 = honest).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "calibration"))

from calib_sim import SPEC, render_setup

from service.calibration.handeye import calibrate_handeye
from service.geometry import rotation_angle_rad
from service.vision.charuco import drop_reason

N_SEEDS = 50
N_POSES = 15
NOISE_PX = 0.2
#: Each setup gets its own rigs (eye-to-hand on the same seeds as eye-in-hand is the same
#: problem with the frames swapped and gives the same numbers).
SEED_OFFSET = {
    "eye-in-hand": 0,
    "eye-to-hand": 2000,
    "robot-world": 1000,
    "eye-in-hand+robot-noise": 0,
}


def _err(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    return (
        float(np.linalg.norm(A[:3, 3] - B[:3, 3]) * 1000),
        float(np.degrees(rotation_angle_rad(A[:3, :3], B[:3, :3]))),
    )


def _scenario(
    name: str, seeds: range
) -> tuple[dict[str, list[tuple[float, float]]], dict[str, Any]]:
    setup = "eye-to-hand" if name == "eye-to-hand" else "eye-in-hand"
    robot_noise = (0.1, 0.01) if name == "eye-in-hand+robot-noise" else None
    errs: dict[str, list[tuple[float, float]]] = {}
    sig_t, sig_r, zs, t_solve = [], [], [], []
    for seed in seeds:
        v = render_setup(
            setup,
            seed + SEED_OFFSET[name],
            n_poses=N_POSES,
            robot_noise=robot_noise,
        )
        dets = v.detections(noise_px=NOISE_PX, seed=seed)
        # Views showing under half the board are dropped, as the CLI and the rig solve do.
        keep = [i for i, d in enumerate(dets) if drop_reason(d, SPEC, 0.5) is None]
        dets = [dets[i] for i in keep]
        T_base_ee = [v.T_base_ee[i] for i in keep]
        t0 = time.perf_counter()
        kw: dict[str, Any] = (
            {} if robot_noise else {"robot_sigma_mm": None, "robot_sigma_deg": None}
        )
        r = calibrate_handeye(T_base_ee, dets, v.camera, SPEC, setup=setup, **kw)  # type: ignore[arg-type]
        t_solve.append(time.perf_counter() - t0)
        rw = name == "robot-world"
        truth = v.Z_true if rw else v.X_true
        for s in r.initial:
            errs.setdefault(s.method, []).append(_err(s.Z if rw else s.X, truth))
        errs.setdefault("refined", []).append(_err(r.Z if rw else r.X, truth))
        if name == "robot-world":
            zs.append(_err(r.X, v.X_true))
            sig_t.append(float(np.linalg.norm(r.sigma_Z_t_mm)))
            sig_r.append(float(np.linalg.norm(r.sigma_Z_r_deg)))
        else:
            sig_t.append(r.sigma_translation_mm)
            sig_r.append(r.sigma_rotation_deg)
    ref = np.array(errs["refined"])
    rms_t, rms_r = np.sqrt(np.mean(ref**2, axis=0))
    extra = {
        "sigma_ratio_t": float(rms_t / np.median(sig_t)),
        "sigma_ratio_r": float(rms_r / np.median(sig_r)),
        "solve_s_median": float(np.median(t_solve)),
        "X_of_robot_world": np.array(zs) if zs else None,
    }
    return errs, extra


def run(quick: bool = False) -> list[dict[str, Any]]:
    seeds = range(5 if quick else N_SEEDS)
    rows: list[dict[str, Any]] = []
    names = ["eye-in-hand", "eye-to-hand", "robot-world"] + (
        [] if quick else ["eye-in-hand+robot-noise"]
    )
    for name in names:
        errs, extra = _scenario(name, seeds)
        target = "T_base_board" if name == "robot-world" else "X"
        best_t = min(float(np.median(np.array(v)[:, 0])) for k, v in errs.items() if k != "refined")
        best_r = min(float(np.median(np.array(v)[:, 1])) for k, v in errs.items() if k != "refined")
        for method, e in errs.items():
            a = np.array(e)
            for q, lab in ((50, "median"), (95, "p95")):
                rows.append(
                    {
                        "benchmark": f"handeye/{name}",
                        "metric": f"{method} {target} translation {lab}",
                        "value": round(float(np.percentile(a[:, 0], q)), 4),
                        "unit": "mm",
                        "note": f"{len(a)} seeds, {N_POSES} poses, {NOISE_PX} px",
                    }
                )
                rows.append(
                    {
                        "benchmark": f"handeye/{name}",
                        "metric": f"{method} {target} rotation {lab}",
                        "value": round(float(np.percentile(a[:, 1], q)), 5),
                        "unit": "deg",
                        "note": f"{len(a)} seeds",
                    }
                )
        ref = np.array(errs["refined"])
        rows.append(
            {
                "benchmark": f"handeye/{name}",
                "metric": "refined / best closed-form, translation median",
                "value": round(float(np.median(ref[:, 0])) / best_t, 3),
                "unit": "ratio",
                "note": "<= 0.5 wanted",
            }
        )
        rows.append(
            {
                "benchmark": f"handeye/{name}",
                "metric": "refined / best closed-form, rotation median",
                "value": round(float(np.median(ref[:, 1])) / best_r, 3),
                "unit": "ratio",
                "note": "<= 0.5 wanted",
            }
        )
        rows.append(
            {
                "benchmark": f"handeye/{name}",
                "metric": "rms error / predicted 1-sigma, translation",
                "value": round(extra["sigma_ratio_t"], 3),
                "unit": "ratio",
                "note": "1/1.5..1.5 wanted",
            }
        )
        rows.append(
            {
                "benchmark": f"handeye/{name}",
                "metric": "rms error / predicted 1-sigma, rotation",
                "value": round(extra["sigma_ratio_r"], 3),
                "unit": "ratio",
                "note": "1/1.5..1.5 wanted",
            }
        )
        rows.append(
            {
                "benchmark": f"handeye/{name}",
                "metric": "solve time median (all methods + refinement)",
                "value": round(extra["solve_s_median"], 3),
                "unit": "s",
                "note": "2 shared cores, busy",
            }
        )
        if extra["X_of_robot_world"] is not None:
            a = extra["X_of_robot_world"]
            rows.append(
                {
                    "benchmark": f"handeye/{name}",
                    "metric": "refined T_ee_camera translation median",
                    "value": round(float(np.median(a[:, 0])), 4),
                    "unit": "mm",
                    "note": "",
                }
            )
            rows.append(
                {
                    "benchmark": f"handeye/{name}",
                    "metric": "refined T_ee_camera rotation median",
                    "value": round(float(np.median(a[:, 1])), 5),
                    "unit": "deg",
                    "note": "",
                }
            )
    return rows


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(f"{row['benchmark']:32s} {row['metric']:52s} {row['value']:>10} {row['unit']}")
