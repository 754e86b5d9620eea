"""Stereo extrinsics: accuracy for every model pair, and whether the reported 1-sigma is honest.

Simulated: rendered 640x360 pairs (``tests/calibration/stereo_sim``: a 6 cm pair, 12 pairs
of views, the tabletop board, every corner in both images), intrinsics exact, for
pinhole+pinhole, rational+rational, pinhole+rational, fisheye+fisheye and fisheye+pinhole.
Per model pair over seeds: the worst translation (mm) and rotation (deg) error, the fit's rms
against the rendered corner noise (rms of detected - true), and the RMS error over seeds
against the RMS reported 1-sigma (translation and rotation norms; 1.0 = honest, 1/1.5..1.5
wanted).

Real: every stereo set found (``../shared/data/real/opencv_chessboard_stereo``; sets under
``tests/data/real`` with left/right pairs are listed in ``REAL_SETS`` as they are added), each
camera calibrated on its own images (pinhole), then stereo. The reported 1-sigma against the
delete-d jackknife spread for d = 2 and 3 over every subset of pairs left out
((n - d) / (d C(n, d)) sum (theta_s - mean)^2), which the solver itself does not compute (it
leaves one out): within x2 wanted.
"""

from __future__ import annotations

import itertools
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "calibration"))

from stereo_sim import render_pairs  # noqa: E402

from service.calibration.stereo import StereoResult, stereo_calibrate  # noqa: E402
from service.calibration.stereo_solve import pose_delta  # noqa: E402
from service.vision.camera import CameraModel  # noqa: E402
from service.vision.charuco import CharucoDetection  # noqa: E402
from service.vision.targets import CharucoSpec  # noqa: E402

MODEL_PAIRS = [
    ("pinhole", "pinhole"),
    ("rational", "rational"),
    ("pinhole", "rational"),
    ("fisheye", "fisheye"),
    ("fisheye", "pinhole"),
]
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


Loaded = tuple[CameraModel, CameraModel, list[Any], CharucoSpec]


def _chessboard_pairs(d: Path, names: list[str], square_m: float) -> Loaded | None:
    """OpenCV's / Bouguet's sample pairs ``left<NN>.jpg``, ``right<NN>.jpg``: 9x6 inner corners
    (the corner ids of a 10x7 ChArUco board), each camera calibrated on its own images."""
    import cv2

    from service.calibration.intrinsics import IntrinsicsConfig, calibrate_intrinsics
    from service.vision.charuco import CharucoFrames

    if not d.is_dir():
        return None
    spec = CharucoSpec(
        squares_x=10,
        squares_y=7,
        square_length_m=square_m,
        marker_length_m=square_m / 2,
        dictionary="DICT_4X4_50",
    )
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1)

    def detect(path: Path) -> CharucoDetection:
        g = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (9, 6))
        if not ok:
            raise RuntimeError(f"no chessboard in {path}")
        c = cv2.cornerSubPix(g, c, (5, 5), (-1, -1), crit)
        return CharucoDetection(
            ids=np.arange(54), corners_px=c.reshape(-1, 2), n_markers=0, image_size=(640, 480)
        )

    sides = []
    for side in ("left", "right"):
        dets = [detect(d / f"{side}{n}.jpg") for n in names]
        frames = CharucoFrames(
            indices=tuple(range(len(dets))),
            names=tuple(names),
            detections=tuple(dets),
            dropped=(),
            image_size=(640, 480),
        )
        cal = calibrate_intrinsics(
            frames, spec, "pinhole", config=IntrinsicsConfig(outlier_floor_px=10.0)
        )
        sides.append((cal.camera, dets))
        _COVS[d.name + side] = cal.covariance
    return sides[0][0], sides[1][0], list(zip(sides[0][1], sides[1][1], strict=True)), spec


#: each camera's intrinsics covariance, by set directory name + side (filled by the loader)
_COVS: dict[str, Any] = {}
_NAMES = [f"{i:02d}" for i in [*range(1, 10), *range(11, 15)]]
BOUGUET = ROOT / "tests" / "data" / "real" / "bouguet_stereo_example5"


#: real stereo sets: name -> loader (left, right, pairs, spec) or None when absent
REAL_SETS: dict[str, Callable[[], Loaded | None]] = {
    # the print's square is undocumented: 25 mm as the sample's left_intrinsics.yml records it
    "opencv_chessboard_stereo": lambda: _chessboard_pairs(
        SHARED / "opencv_chessboard_stereo", _NAMES, 0.025
    ),
    # the same 13 pairs (byte-identical), Bouguet's 30 mm squares and his published result
    "bouguet_stereo_example5": lambda: _chessboard_pairs(BOUGUET, _NAMES, 0.030),
}


def _real(name: str, quick: bool) -> list[dict[str, Any]]:
    loaded = REAL_SETS[name]()
    b = f"stereo/real/{name}"
    if loaded is None:
        return [_row(b, "skipped", 0, "", "data set absent")]
    left, right, pairs, spec = loaded
    r = stereo_calibrate(left, right, pairs, spec)
    rows = [
        _row(b, "baseline", round(r.baseline_m * 1000, 3), "mm", f"{r.n_pairs} pairs"),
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
    covs = (_COVS.get(name + "left"), _COVS.get(name + "right"))
    ri = stereo_calibrate(left, right, pairs, spec, intrinsics_cov=covs)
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
    for name in REAL_SETS:
        rows.extend(_real(name, quick))
    return rows


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(
            f"{row['benchmark']:<40} {row['metric']:<50} {row['value']!s:>10} {row['unit']:<6} {row['note']}"
        )
