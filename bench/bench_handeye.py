"""Hand-eye accuracy: every OpenCV closed-form method against the reprojection refinement.

Rendered rigs (640x360 views of the tabletop board, 15 poses, tilt up to 40 deg, roll +-60),
ChArUco detections plus 0.2 px iid corner noise per axis, robot poses exact (the refinement is
told so). Setups: eye-in-hand (X = T_ee_camera), eye-to-hand (X = T_base_camera), and
robot-world (the eye-in-hand rig, scoring both X and the board's pose in the base frame Z).
A sensitivity row adds 0.1 mm / 0.01 deg robot pose noise (the refinement models it), and an
unmodelled one 0.5 mm / 0.05 deg while the refinement is told 0.1 / 0.01 (the leave-k-out
spread has to catch it). Reported per method: median and 95th percentile of the translation
(mm) and rotation (deg) error over seeds; for the refinement also the ratio of the RMS error to
its own predicted 1-sigma (1.0 = honest), for the reported total and for the model part alone.

Real sets (every one ``tests/calibration/handeye_real`` finds): the 1-sigma's components
(formal, FK, the one-step and the re-solved leave-k-out spread, total), the reported total over
the re-solved spread (x2 wanted), the closed-form methods' distance from the refined result and
the published estimate's.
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
    "eye-in-hand+unmodelled-robot": 300,
}
#: Robot pose noise rendered per scenario (mm, deg per axis); the solve is told 0.1 / 0.01.
ROBOT_NOISE = {"eye-in-hand+robot-noise": (0.1, 0.01), "eye-in-hand+unmodelled-robot": (0.5, 0.05)}


def _err(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    return (
        float(np.linalg.norm(A[:3, 3] - B[:3, 3]) * 1000),
        float(np.degrees(rotation_angle_rad(A[:3, :3], B[:3, :3]))),
    )


def _scenario(
    name: str, seeds: range
) -> tuple[dict[str, list[tuple[float, float]]], dict[str, Any]]:
    setup = "eye-to-hand" if name == "eye-to-hand" else "eye-in-hand"
    robot_noise = ROBOT_NOISE.get(name)
    errs: dict[str, list[tuple[float, float]]] = {}
    sig_t, sig_r, zs, t_solve = [], [], [], []
    mod_t, mod_r = [], []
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
        u = r.uncertainty_Z if rw else r.uncertainty_X
        assert u is not None
        mod_t.append(u.model.translation_norm_mm)
        mod_r.append(u.model.rotation_norm_deg)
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
        "model_ratio_t": float(rms_t / np.median(mod_t)),
        "model_ratio_r": float(rms_r / np.median(mod_r)),
        "solve_s_median": float(np.median(t_solve)),
        "X_of_robot_world": np.array(zs) if zs else None,
    }
    return errs, extra


def run(quick: bool = False) -> list[dict[str, Any]]:
    seeds = range(5 if quick else N_SEEDS)
    rows: list[dict[str, Any]] = []
    names = ["eye-in-hand", "eye-to-hand", "robot-world"] + (
        [] if quick else ["eye-in-hand+robot-noise", "eye-in-hand+unmodelled-robot"]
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
        for ax, unit in (("t", "translation"), ("r", "rotation")):
            rows.append(
                {
                    "benchmark": f"handeye/{name}",
                    "metric": f"rms error / model-only 1-sigma (formal + FK), {unit}",
                    "value": round(extra[f"model_ratio_{ax}"], 3),
                    "unit": "ratio",
                    "note": "without the leave-k-out spread",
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
    rows.extend(real_rows())
    return rows


def _real_row(name: str, metric: str, value: float, unit: str, note: str = "") -> dict[str, Any]:
    return {
        "benchmark": f"handeye/real/{name}",
        "metric": metric,
        "value": round(value, 4),
        "unit": unit,
        "note": note,
    }


def _component_rows(name: str, x: str, u: Any, exact: Any) -> list[dict[str, Any]]:
    rows = []
    parts = [("formal", u.formal), ("fk", u.fk), ("model", u.model)]
    parts += [("leave-k-out one-step", u.leave_k_out), ("leave-k-out re-solved", exact)]
    parts += [("total (reported)", u.total)]
    for label, p in parts:
        rows.append(_real_row(name, f"{x} 1-sigma {label}", p.translation_norm_mm, "mm"))
        rows.append(_real_row(name, f"{x} 1-sigma {label}", p.rotation_norm_deg, "deg"))
    rows.append(
        _real_row(
            name,
            f"{x} total / re-solved leave-k-out, translation",
            u.total.translation_norm_mm / exact.translation_norm_mm,
            "ratio",
            "0.5..2 wanted",
        )
    )
    rows.append(
        _real_row(
            name,
            f"{x} total / re-solved leave-k-out, rotation",
            u.total.rotation_norm_deg / exact.rotation_norm_deg,
            "ratio",
            "0.5..2 wanted",
        )
    )
    return rows


def real_rows() -> list[dict[str, Any]]:
    """The real hand-eye sets on this machine (see the module docstring)."""
    import handeye_real

    from service.calibration.handeye_poses import calibrate_handeye_poses

    rows: list[dict[str, Any]] = []
    for name in handeye_real.available():
        s = handeye_real.LOADERS[name][1]()
        args = (s.T_base_ee, s.detections, s.camera, s.spec)
        t0 = time.perf_counter()
        r = calibrate_handeye(*args, setup=s.setup)  # type: ignore[arg-type]
        t_one = time.perf_counter() - t0
        t0 = time.perf_counter()
        ex = calibrate_handeye(*args, setup=s.setup, resolve_leave_out=True)  # type: ignore[arg-type]
        t_ex = time.perf_counter() - t0
        assert r.uncertainty_X is not None and ex.uncertainty_X is not None
        assert ex.uncertainty_X.leave_k_out is not None
        note = f"{len(s.T_base_ee)} views, rms {r.rms_px:.2f} px"
        rows.append(_real_row(name, "views", len(s.T_base_ee), "", note))
        rows += _component_rows(name, r.x_name, r.uncertainty_X, ex.uncertainty_X.leave_k_out)
        cf = [_err(i.X, r.X) for i in r.initial]
        for i, (t_mm, r_deg) in zip(r.initial, cf, strict=True):
            rows.append(_real_row(name, f"closed-form {i.method} from refined", t_mm, "mm"))
            rows.append(_real_row(name, f"closed-form {i.method} from refined", r_deg, "deg"))
        if s.published_X is not None:
            t_mm, r_deg = _err(s.published_X, r.X)
            rows.append(_real_row(name, "published from refined", t_mm, "mm", s.published_what))
            rows.append(_real_row(name, "published from refined", r_deg, "deg", s.published_what))
        rows.append(_real_row(name, "solve time, one-step leave-k-out", t_one, "s"))
        rows.append(_real_row(name, "solve time, re-solved leave-k-out", t_ex, "s"))
    pairs = handeye_real.moveit_pose_pairs()
    if pairs is not None:
        name = "moveit_calibration_handeye"
        p = calibrate_handeye_poses(*pairs, setup="eye-to-hand")
        u = p.uncertainty_X
        assert u.leave_k_out is not None
        note = f"{len(pairs[0])} pose pairs, re-solved leave-{p.leave_k_out.k if p.leave_k_out else 0}-out"
        rows.append(_real_row(name, "sample sigma (residuals)", p.sigma_sample_mm, "mm", note))
        rows.append(_real_row(name, "sample sigma (residuals)", p.sigma_sample_deg, "deg", note))
        for label, q in (
            ("formal", u.formal),
            ("fk", u.fk),
            ("leave-k-out re-solved", u.leave_k_out),
            ("total (reported)", u.total),
        ):
            rows.append(_real_row(name, f"{p.x_name} 1-sigma {label}", q.translation_norm_mm, "mm"))
            rows.append(_real_row(name, f"{p.x_name} 1-sigma {label}", q.rotation_norm_deg, "deg"))
        rows.append(
            _real_row(
                name,
                f"{p.x_name} total / leave-k-out, translation",
                u.total.translation_norm_mm / u.leave_k_out.translation_norm_mm,
                "ratio",
                "0.5..2 wanted",
            )
        )
        for m, X in p.initial:
            rows.append(_real_row(name, f"closed-form {m} from refined", _err(X, p.X)[0], "mm"))
        rows.append(
            _real_row(
                name,
                "published from refined (translation, published to 1 mm)",
                float(np.linalg.norm(p.X[:3, 3] - handeye_real.MOVEIT_PUBLISHED_T) * 1000),
                "mm",
            )
        )
    return rows


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(f"{row['benchmark']:32s} {row['metric']:52s} {row['value']:>10} {row['unit']}")
