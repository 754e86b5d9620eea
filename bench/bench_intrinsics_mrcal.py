"""Intrinsics against mrcal on the same corners: Calwatch, plain cv2.calibrateCamera and mrcal.

24 rendered 1280x720 views of ``calib_sim.INTRINSICS_SPEC`` (``calib_sim.intrinsics_poses``,
the recommended capture) per lens; the corners are detected once and every solver gets the same
ones. mrcal is Debian's python3-mrcal (2.2) under ``/usr/bin/python3`` (``bench/mrcal_solve.py``,
corners passed as an .npz file); its nearest model to each lens: OPENCV5 for the pinhole,
OPENCV8 for the rational and for the fisheye (mrcal 2.2 has no equidistant model).

Figure per solver: the projection error over the full image against the rendered truth (a 20 px
grid, border pixels included): each grid pixel's ray through the estimated lens, rotated by the
one rotation that best aligns the estimated rays with the true ones (what the board poses
absorb), projected through the true lens, minus the pixel; mean and max of its length. Also
the rim maximum (the grid pixels beyond 90 % of the corner radius) and, for Calwatch and mrcal,
their own 1-sigma projection uncertainty at the image corners (worst direction).

Quick mode (``make bench``): the recommended capture, pinhole, one noise draw.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "calibration"))

from calib_sim import (
    DENSE_SPEC,
    INTRINSICS_SPEC,
    board_poses_in_camera,
    camera_model,
    intrinsics_poses,
    random_X,
    with_noise,
)

from service.calibration.intrinsics import calibrate_intrinsics
from service.geometry import invert
from service.sim import Scene, SimBoard, SimCamera, render_frame
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, CharucoFrames, detect_charuco
from service.vision.targets import CharucoSpec

SIZE = (1280, 720)
N_VIEWS = 24
SEED = 1
NOISE_PX = 0.2
SYSTEM_PYTHON = "/usr/bin/python3"
MRCAL_SCRIPT = Path(__file__).resolve().parent / "mrcal_solve.py"
MRCAL_MODEL = {"pinhole": "LENSMODEL_OPENCV5", "rational": "LENSMODEL_OPENCV8"}
MRCAL_MODEL["fisheye"] = "LENSMODEL_OPENCV8"


#: capture name -> its board: ``fill`` is the recommended capture (``calib_sim.intrinsics_poses``:
#: the 36x20 board overfilling the image, tilted 30 degrees); ``whole`` the board of 12x8 squares
#: whole in every view at random distances, offsets and tilts up to 40 degrees
#: (``calib_sim.board_poses_in_camera``), as most captures are made.
CAPTURES = {"fill": INTRINSICS_SPEC, "whole": DENSE_SPEC}


def render_capture(
    model: str, capture: str = "fill", seed: int = SEED, n_views: int = N_VIEWS
) -> tuple[list[CharucoDetection], CameraModel]:
    """The detections of ``n_views`` rendered views of ``capture`` and the true lens."""
    rng = np.random.default_rng([seed, 4])
    cam = camera_model(model, SIZE)
    spec = CAPTURES[capture]
    T_base_cam = random_X(rng)
    if capture == "fill":
        T_cbs = intrinsics_poses(cam, rng, spec=spec, n_views=n_views)
    else:
        T_cbs = board_poses_in_camera(cam, rng, n_views, spec=spec, max_tilt_deg=40.0, spread=0.8)
    T_ee_board = random_X(rng)
    scene = Scene(
        cameras=(SimCamera(camera_id="cam", model=cam, parent="base", T_parent_camera=T_base_cam),),
        board=SimBoard(spec=spec, parent="ee", T_parent_board=T_ee_board),
        table_z_m=None,
        texture_seed=seed,
    )
    dets = []
    for i, Tcb in enumerate(T_cbs):
        T_bee = T_base_cam @ Tcb @ invert(T_ee_board)
        im = render_frame(scene, "cam", T_bee, 0.0, np.random.default_rng([seed, 5, i]))
        dets.append(detect_charuco(im, spec))
    return dets, cam


def image_grid(cam: CameraModel, step_px: float = 20.0) -> np.ndarray:
    """(N, 2) pixel grid over the full image, border pixels included."""
    us = np.linspace(0, cam.width - 1, int(np.ceil((cam.width - 1) / step_px)) + 1)
    vs = np.linspace(0, cam.height - 1, int(np.ceil((cam.height - 1) / step_px)) + 1)
    return np.array([(u, v) for v in vs for u in us])


def rays_of(cam: CameraModel, px: np.ndarray) -> np.ndarray:
    """(N, 3) unit rays through ``px`` (N, 2)."""
    r = np.column_stack([cam.normalize(px), np.ones(len(px))])
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def error_vs_truth_px(true_cam: CameraModel, est_rays: np.ndarray, px: np.ndarray) -> np.ndarray:
    """(N,) |true(R^T b) - px| for the estimated rays b through ``px``, R the best-fit rotation
    of the true rays onto the estimated ones."""
    a = rays_of(true_cam, px)
    U, _, Vt = np.linalg.svd(est_rays.T @ a)
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt  # b ~ R a
    return np.asarray(np.linalg.norm(true_cam.project(est_rays @ R) - px, axis=1))


def _opencv(model: str, dets: list[CharucoDetection], spec: CharucoSpec) -> CameraModel:
    obj = [d.object_points(spec).astype(np.float32) for d in dets]
    img = [d.corners_px.astype(np.float32) for d in dets]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    if model == "fisheye":
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        _, K, D, _, _ = cv2.fisheye.calibrate(
            [o.reshape(1, -1, 3) for o in obj],
            [i.reshape(1, -1, 2) for i in img],
            SIZE,
            np.eye(3),
            np.zeros(4),
            flags=flags,
            criteria=crit,
        )
    else:
        flags = cv2.CALIB_RATIONAL_MODEL if model == "rational" else 0
        _, K, D, _, _ = cv2.calibrateCamera(obj, img, SIZE, None, None, flags=flags, criteria=crit)
    n = {"pinhole": 5, "rational": 8, "fisheye": 4}[model]
    return CameraModel(
        model=model,  # type: ignore[arg-type]
        width=SIZE[0],
        height=SIZE[1],
        K=K,
        dist=np.asarray(D).reshape(-1)[:n],
    )


def mrcal_available() -> str | None:
    """None when mrcal runs under the system Python, else why not."""
    if shutil.which(SYSTEM_PYTHON) is None:
        return f"{SYSTEM_PYTHON} is absent"
    r = subprocess.run(
        [SYSTEM_PYTHON, "-c", "import mrcal"], capture_output=True, text=True, timeout=60
    )
    return None if r.returncode == 0 else "python3-mrcal is not installed for the system Python"


def mrcal_solve(
    model: str,
    dets: list[CharucoDetection],
    spec: CharucoSpec,
    grid: np.ndarray,
    focal_px: float,
) -> dict[str, Any]:
    """mrcal's solve of ``dets`` (subprocess): its rays through ``grid``, intrinsics, warp,
    outliers, rms and its projection uncertainty at ``grid``."""
    w, h = spec.squares_x - 1, spec.squares_y - 1
    obs = np.full((len(dets), h, w, 3), -1.0)
    for k, d in enumerate(dets):
        r, c = np.divmod(d.ids, w)
        obs[k, r, c, :2] = d.corners_px
        obs[k, r, c, 2] = 1.0
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(
            src,
            obs=obs,
            size=np.array(SIZE),
            spacing_m=spec.square_length_m,
            lensmodel=MRCAL_MODEL[model],
            focal_px=focal_px,
            grid_px=grid,
            n_sigma=len(IMAGE_CORNERS),
        )
        r = subprocess.run(
            [SYSTEM_PYTHON, str(MRCAL_SCRIPT), str(src), str(dst)],
            capture_output=True,
            text=True,
            timeout=600,
        )
        if r.returncode != 0:
            raise RuntimeError(f"mrcal failed: {r.stderr.strip()[-2000:]}")
        z = np.load(dst)
        return {k: np.asarray(z[k]) for k in z.files}


def _rim_mask(cam: CameraModel, grid: np.ndarray) -> np.ndarray:
    """(N,) the grid pixels beyond 90 % of the image-corner radius from the principal point."""
    c = np.array([cam.cx, cam.cy])
    rim = np.max(np.linalg.norm(np.array([[0, 0], [SIZE[0] - 1, SIZE[1] - 1]]) - c, axis=1))
    return np.asarray(np.linalg.norm(grid - c, axis=1) > 0.9 * rim)


IMAGE_CORNERS = np.array([[0, 0], [SIZE[0] - 1, 0], [0, SIZE[1] - 1], [SIZE[0] - 1, SIZE[1] - 1.0]])


def solve_all(
    model: str, dets: list[CharucoDetection], cam: CameraModel, spec: CharucoSpec
) -> dict[str, dict[str, Any]]:
    """Per solver (calwatch, opencv, mrcal when it runs): mean, max and rim-max error against
    the truth (px), solve time (s) and what else it reports."""
    grid = image_grid(cam)
    rim = _rim_mask(cam, grid)

    def figures(err: np.ndarray) -> dict[str, float]:
        return {
            "mean": float(np.mean(err)),
            "max": float(np.max(err)),
            "rim_max": float(np.max(err[rim])),
        }

    frames = CharucoFrames(
        indices=tuple(range(len(dets))),
        names=tuple(f"v{i}" for i in range(len(dets))),
        detections=tuple(dets),
        dropped=(),
        image_size=SIZE,
    )
    out: dict[str, dict[str, Any]] = {}
    t = time.perf_counter()
    r = calibrate_intrinsics(frames, spec, model)  # type: ignore[arg-type]
    out["calwatch"] = {
        **figures(error_vs_truth_px(cam, rays_of(r.camera, grid), grid)),
        "time_s": time.perf_counter() - t,
        "outliers": r.n_outlier_corners,
        "warp_used": bool(r.board_warp.get("used")),
        "corner_sigma": float(np.max(r.projection_sigma_px(IMAGE_CORNERS))),
        "cv_ratio": r.cross_validation.ratio if r.cross_validation else float("nan"),
    }
    t = time.perf_counter()
    ocv = _opencv(model, dets, spec)
    out["opencv"] = {
        **figures(error_vs_truth_px(cam, rays_of(ocv, grid), grid)),
        "time_s": time.perf_counter() - t,
    }
    if mrcal_available() is None:
        t = time.perf_counter()
        m = mrcal_solve(model, dets, spec, np.vstack([grid, IMAGE_CORNERS]), focal_px=cam.fx)
        out["mrcal"] = {
            **figures(error_vs_truth_px(cam, m["rays"][: len(grid)], grid)),
            "time_s": time.perf_counter() - t,
            "outliers": int(m["n_outliers"]),
            "warp_mm": [float(1e3 * w) for w in m["calobject_warp_m"]],
            "corner_sigma": float(np.nanmax(m["worst_sigma_px"][len(grid) :])),
        }
    return out


def _rows(label: str, model: str, runs: list[dict[str, dict[str, Any]]]) -> list[dict[str, Any]]:
    """Table rows of one capture and lens: each figure averaged over ``runs`` (noise draws)."""
    rows: list[dict[str, Any]] = []
    n = len(runs)
    for solver in runs[0]:

        def avg(key: str, solver: str = solver) -> float:
            return float(np.mean([run[solver][key] for run in runs]))

        note = ""
        if solver == "mrcal":
            note = (
                f"{MRCAL_MODEL[model]}; {avg('outliers'):.0f} corners rejected; own corner "
                f"1-sigma {avg('corner_sigma'):.3f} px"
            )
        elif solver == "calwatch":
            note = (
                f"{avg('outliers'):.0f} corners rejected; warp kept in "
                f"{sum(run[solver]['warp_used'] for run in runs)} of {n}; own corner 1-sigma "
                f"{avg('corner_sigma'):.3f} px; cross-validation ratio {avg('cv_ratio'):.2f}"
            )
        for key in ("mean", "max", "rim_max"):
            rows.append(
                {
                    "benchmark": "intrinsics_mrcal",
                    "metric": f"{label}_{model}_{solver}_{key}_error_vs_truth",
                    "value": round(avg(key), 4),
                    "unit": "px",
                    **(
                        {"note": note + (f" (mean of {n} noise draws)" if n > 1 else "")}
                        if key == "mean" and note
                        else {}
                    ),
                }
            )
        rows.append(
            {
                "benchmark": "intrinsics_mrcal",
                "metric": f"{label}_{model}_{solver}_solve_time",
                "value": round(avg("time_s"), 2),
                "unit": "s",
            }
        )
    return rows


def run(quick: bool = False) -> list[dict[str, Any]]:
    """Quick: the recommended capture, pinhole, as rendered and with one draw of 0.2 px noise.
    Full: both captures, every lens, three noise draws."""
    models = ["pinhole"] if quick else ["pinhole", "rational", "fisheye"]
    captures = ["fill"] if quick else list(CAPTURES)
    draws = (1,) if quick else (1, 2, 3)
    rows: list[dict[str, Any]] = []
    why = mrcal_available()
    if why is not None:
        rows.append(
            {
                "benchmark": "intrinsics_mrcal",
                "metric": "mrcal",
                "value": None,
                "unit": "",
                "note": f"mrcal columns skipped: {why}",
            }
        )
    for capture in captures:
        spec = CAPTURES[capture]
        for model in models:
            dets, cam = render_capture(model, capture)
            rows += _rows(capture, model, [solve_all(model, dets, cam, spec)])
            noisy = [solve_all(model, with_noise(dets, NOISE_PX, s), cam, spec) for s in draws]
            rows += _rows(f"{capture}_noisy", model, noisy)
    return rows


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(row)
