"""Stereo extrinsics: accuracy for every model pair, and whether the reported 1-sigma is honest.

Simulated: rendered 640x360 pairs (``tests/calibration/stereo_sim``: a 6 cm pair, 12 pairs
of views, the tabletop board, every corner in both images), intrinsics exact, for
pinhole+pinhole, rational+rational, pinhole+rational, fisheye+fisheye and fisheye+pinhole.
Per model pair over seeds: the worst translation (mm) and rotation (deg) error, the fit's rms
against the rendered corner noise (rms of detected - true), and the RMS error over seeds
against the RMS reported 1-sigma (translation and rotation norms; 1.0 = honest, 1/1.5..1.5
wanted).

Real: every stereo set of ``tests/calibration/stereo_real`` (``SETS``: OpenCV's sample pairs
at 25 mm, the same pairs as Bouguet's example at 30 mm with his published result, the ROS
fisheye pair with its published intrinsics and rectification). The reported 1-sigma against the
delete-d jackknife spread for d = 2 and 3 over every subset of pairs left out
((n - d) / (d C(n, d)) sum (theta_s - mean)^2), which the solver itself does not compute (it
leaves one out): within x2 wanted.
"""

from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "calibration"))

from stereo_real import SETS  # noqa: E402
from stereo_sim import MODEL_PAIRS, render_pairs  # noqa: E402

from service.calibration.stereo import StereoResult, stereo_calibrate  # noqa: E402
from service.calibration.stereo_solve import pose_delta  # noqa: E402
from service.vision.camera import CameraModel  # noqa: E402
from service.vision.charuco import CharucoDetection  # noqa: E402
from service.vision.targets import CharucoSpec  # noqa: E402

N_PAIRS = 12
SHARED = ROOT.parent / "shared" / "data" / "real"


def _row(bench: str, metric: str, value: float, unit: str, note: str = "") -> dict[str, Any]:
    return {"benchmark": bench, "metric": metric, "value": value, "unit": unit, "note": note}


def _simulated(lm: str, rm: str, seeds: range) -> list[dict[str, Any]]:
    err_t, err_r, sig_t, sig_r, rms_ratio, t_solve = [], [], [], [], [], []
    for seed in seeds:
        rp = render_pairs(lm, rm, 1000 + seed, n_pairs=N_PAIRS)
        t0 = time.perf_counter()
        r = stereo_calibrate(rp.left, rp.right, rp.pairs, rp.spec)
        t_solve.append(time.perf_counter() - t0)
        d = pose_delta(rp.T_left_right, r.T_left_right)
        err_t.append(float(np.linalg.norm(d[:3])) * 1000)
        err_r.append(float(np.degrees(np.linalg.norm(d[3:]))))
        sig_t.append(r.sigma_translation_mm)
        sig_r.append(r.sigma_rotation_deg)
        rms_ratio.append(r.rms_px / rp.corner_error_rms_px())
    b = f"stereo/{lm}+{rm}"
    n = f"{len(seeds)} seeds, {N_PAIRS} pairs"

    def rms(v: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(v))))

    return [
        _row(b, "translation error max", round(max(err_t), 4), "mm", n + "; <= 0.3 wanted"),
        _row(b, "rotation error max", round(max(err_r), 5), "deg", n + "; <= 0.03 wanted"),
        _row(
            b,
            "rms / rendered corner noise, worst",
            round(max(rms_ratio, key=lambda x: abs(x - 1)), 3),
            "ratio",
            "0.8..1.2 wanted",
        ),
        _row(
            b,
            "rms error / rms reported 1-sigma, translation",
            round(rms(err_t) / rms(sig_t), 3),
            "ratio",
            "1/1.5..1.5 wanted",
        ),
        _row(
            b,
            "rms error / rms reported 1-sigma, rotation",
            round(rms(err_r) / rms(sig_r), 3),
            "ratio",
            "1/1.5..1.5 wanted",
        ),
        _row(b, "reported 1-sigma translation, median", round(float(np.median(sig_t)), 4), "mm", n),
        _row(
            b,
            "solve time median (with the jackknife)",
            round(float(np.median(t_solve)), 3),
            "s",
            "2 shared cores",
        ),
    ]


def _delete_d_sigma(
    left: CameraModel,
    right: CameraModel,
    pairs: list[tuple[CharucoDetection, CharucoDetection]],
    spec: CharucoSpec,
    full: StereoResult,
    d: int,
) -> tuple[float, float]:
    """Delete-d jackknife 1-sigma (translation norm mm, rotation norm deg) over every subset."""
    n = len(pairs)
    deltas = []
    for out in itertools.combinations(range(n), d):
        keep = [pairs[i] for i in range(n) if i not in out]
        r = stereo_calibrate(left, right, keep, spec, leave_out=False)
        deltas.append(pose_delta(full.T_left_right, r.T_left_right))
    a = np.array(deltas)
    a -= a.mean(axis=0)
    cov = (n - d) / (d * len(deltas)) * (a.T @ a)
    var = np.diag(cov)
    return float(np.sqrt(var[:3].sum())) * 1000, float(np.degrees(np.sqrt(var[3:].sum())))


def _against_published_rotation(r: StereoResult) -> list[dict[str, Any]]:
    """The ROS fisheye pair: rotation and baseline direction from its published rectification
    (R_right_left = R2^T R1, T along R2^T x; its length is in an unrecorded unit)."""
    import json

    from service.geometry import rotation_angle_rad

    exp = json.loads((ROS_FISHEYE / "expected.json").read_text())
    R1, R2 = np.array(exp["R1_left"]), np.array(exp["R2_right"])
    R_rl = R2.T @ R1
    t_rl = R2.T @ np.array([exp["Tx_rectified"], 0.0, 0.0])
    T_rl = np.linalg.inv(r.T_left_right)
    b = "stereo/real/ros_fisheye_stereo"
    dr = float(np.degrees(rotation_angle_rad(T_rl[:3, :3], R_rl)))
    u = T_rl[:3, 3] / np.linalg.norm(T_rl[:3, 3])
    v = t_rl / np.linalg.norm(t_rl)
    da = float(np.degrees(np.arccos(np.clip(u @ v, -1.0, 1.0))))
    return [
        _row(b, "rotation - published", round(dr, 4), "deg", "published from 46 pairs"),
        _row(
            b,
            "(rotation - published) / reported 1-sigma",
            round(dr / r.sigma_rotation_deg, 3),
            "ratio",
            "published sigma unknown",
        ),
        _row(b, "baseline direction - published", round(da, 4), "deg"),
    ]


ROS_FISHEYE = ROOT / "tests" / "data" / "real" / "ros_fisheye_stereo"
BOUGUET = ROOT / "tests" / "data" / "real" / "bouguet_stereo_example5"


def _real(name: str, quick: bool) -> list[dict[str, Any]]:
    loaded = SETS[name]()
    b = f"stereo/real/{name}"
    if loaded is None:
        return [_row(b, "skipped", 0, "", "data set absent")]
    left, right, pairs, spec = loaded.left, loaded.right, loaded.pairs, loaded.spec
    r = stereo_calibrate(left, right, pairs, spec)
    unit_note = (
        "; the square is 1 unit (not recorded): mm are 1/1000 of a square"
        if name == "ros_fisheye_stereo"
        else ""
    )
    rows = [
        _row(b, "baseline", round(r.baseline_m * 1000, 3), "mm", f"{r.n_pairs} pairs{unit_note}"),
        _row(b, "rms", round(r.rms_px, 4), "px"),
        _row(b, "reported 1-sigma translation", round(r.sigma_translation_mm, 4), "mm"),
        _row(b, "reported 1-sigma rotation", round(r.sigma_rotation_deg, 5), "deg"),
        _row(
            b,
            "formal 1-sigma translation",
            round(float(np.linalg.norm(r.formal_sigma_t_mm)), 4),
            "mm",
        ),
        _row(
            b,
            "formal 1-sigma rotation",
            round(float(np.linalg.norm(r.formal_sigma_r_deg)), 5),
            "deg",
        ),
        _row(
            b,
            "square length ratio - 1",
            round(r.square.ratio - 1, 5),
            "ratio",
            f"tolerance {r.square.tolerance:.4f}",
        ),
    ]
    if loaded.covariances != (None, None):
        ri = stereo_calibrate(left, right, pairs, spec, intrinsics_cov=loaded.covariances)
        rows += [
            _row(
                b,
                "with the intrinsics' covariance: 1-sigma translation",
                round(ri.sigma_translation_mm, 4),
                "mm",
                "intrinsics from the same 13 views, propagated",
            ),
            _row(
                b,
                "with the intrinsics' covariance: 1-sigma rotation",
                round(ri.sigma_rotation_deg, 5),
                "deg",
            ),
        ]
    if name == "ros_fisheye_stereo":
        rows.extend(_against_published_rotation(r))
    if name == "bouguet_stereo_example5":
        rows.extend(_against_published(r))
    for d in (2,) if quick else (2, 3):
        st, sr = _delete_d_sigma(left, right, pairs, spec, r, d)
        rows.append(_row(b, f"leave-{d}-out 1-sigma translation", round(st, 4), "mm"))
        rows.append(_row(b, f"leave-{d}-out 1-sigma rotation", round(sr, 5), "deg"))
        rows.append(
            _row(
                b,
                f"reported / leave-{d}-out, translation",
                round(r.sigma_translation_mm / st, 3),
                "ratio",
                "0.5..2 wanted",
            )
        )
        rows.append(
            _row(
                b,
                f"reported / leave-{d}-out, rotation",
                round(r.sigma_rotation_deg / sr, 3),
                "ratio",
                "0.5..2 wanted",
            )
        )
    return rows


def _against_published(r: StereoResult) -> list[dict[str, Any]]:
    """Bouguet's own solve (14 pairs, intrinsics re-estimated; his +- is about 3 sigma)."""
    import json

    from service.geometry import T_from_rvec_tvec, rotation_angle_rad

    exp = json.loads((BOUGUET / "expected.json").read_text())
    T_lr_pub = np.linalg.inv(
        T_from_rvec_tvec(np.array(exp["om_rad"]), np.array(exp["T_mm"]) / 1000.0)
    )
    b = "stereo/real/bouguet_stereo_example5"
    dt = float(np.linalg.norm(r.T_left_right[:3, 3] - T_lr_pub[:3, 3])) * 1000
    dr = float(np.degrees(rotation_angle_rad(r.T_left_right[:3, :3], T_lr_pub[:3, :3])))
    db = r.baseline_m * 1000 - float(exp["baseline_mm"])
    return [
        _row(b, "baseline - published", round(db, 4), "mm", f"published {exp['baseline_mm']}"),
        _row(
            b,
            "|baseline - published| / reported 1-sigma",
            round(abs(db) / r.sigma_baseline_mm, 3),
            "ratio",
        ),
        _row(b, "translation - published", round(dt, 4), "mm"),
        _row(b, "rotation - published", round(dr, 5), "deg"),
        _row(
            b,
            "(translation - published) / reported 1-sigma",
            round(dt / r.sigma_translation_mm, 3),
            "ratio",
            "published sigma not included",
        ),
        _row(
            b,
            "(rotation - published) / reported 1-sigma",
            round(dr / r.sigma_rotation_deg, 3),
            "ratio",
            "published sigma not included",
        ),
    ]


def run(quick: bool = False) -> list[dict[str, Any]]:
    seeds = range(5 if quick else 20)
    rows: list[dict[str, Any]] = []
    for lm, rm in MODEL_PAIRS:
        rows.extend(_simulated(lm, rm, seeds))
    for name in SETS:
        rows.extend(_real(name, quick))
    return rows


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(
            f"{row['benchmark']:<40} {row['metric']:<50} {row['value']!s:>10} {row['unit']:<6} {row['note']}"
        )
