"""Calwatch, plain OpenCV and the published result on the real sets of ``tests/data/real``.

Each ``*_figures`` function loads one set, detects its target, runs Calwatch's public API and
plain OpenCV on the same detections, and returns the figures next to the published ones (a
dict of plain numbers). ``test_real_sets.py`` asserts on them; run this file to print the
README's table::

    .venv/bin/python tests/calibration/real_sets.py

Chessboards: Calwatch's detector (``service.vision``) finds ChArUco boards only, so a
chessboard's inner corners come from ``cv2.findChessboardCorners`` + ``cornerSubPix`` and enter
Calwatch as the ChArUco corners of a board one square larger each way (ids row-major, as
``tests/calibration/test_intrinsics.py`` does for OpenCV's left images); both solvers then get
exactly the same corners.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from service.calibration.handeye import Setup, calibrate_handeye
from service.calibration.intrinsics import IntrinsicsConfig, calibrate_intrinsics
from service.calibration.stereo import stereo_calibrate
from service.geometry import R_to_rvec, invert, rotation_angle_rad
from service.vision.charuco import CharucoDetection, CharucoFrames, board_pose
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]
DATA = Path(__file__).resolve().parents[1] / "data" / "real"
SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"


def intrinsics_config(**options: Any) -> IntrinsicsConfig:
    """IntrinsicsConfig with those of ``options`` that this version of it has.

    Per-corner rejection, the board warp and the optional uncertainty analyses came after the
    first version of the solver; where they are absent the solve is the one without them.
    """
    have = {f.name for f in fields(IntrinsicsConfig)}
    return IntrinsicsConfig(**{k: v for k, v in options.items() if k in have})


def chessboard_spec(inner: tuple[int, int], square_m: float) -> CharucoSpec:
    """The ChArUco spec whose corners are a chessboard's ``inner`` = (cols, rows) corners."""
    return CharucoSpec(
        squares_x=inner[0] + 1,
        squares_y=inner[1] + 1,
        square_length_m=square_m,
        marker_length_m=square_m / 2,
        dictionary="DICT_4X4_50",
    )


def chessboard_detection(
    path: Path,
    inner: tuple[int, int],
    win: int,
    eps: float = 0.1,
    flags: int = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE,
) -> CharucoDetection:
    """The chessboard's inner corners (N, 2) px in ``path``, as a ChArUco detection (ids 0..N-1).

    ``win``: half-size of cornerSubPix's window in px; ``flags``: findChessboardCorners'
    (its default by default). Raises ValueError when the board is not found.
    """
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise ValueError(f"{path}: not an image")
    ok, c = cv2.findChessboardCorners(gray, inner, flags=flags)
    if not ok:
        raise ValueError(f"{path}: no {inner[0]}x{inner[1]} chessboard found")
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, eps)
    c = cv2.cornerSubPix(gray, c, (win, win), (-1, -1), crit)
    n = inner[0] * inner[1]
    h, w = gray.shape
    return CharucoDetection(
        ids=np.arange(n, dtype=np.int32),
        corners_px=c.reshape(-1, 2).astype(np.float64),
        n_markers=0,
        image_size=(w, h),
    )


def _frames(dets: list[CharucoDetection], names: list[str]) -> CharucoFrames:
    return CharucoFrames(
        indices=tuple(range(len(dets))),
        names=tuple(names),
        detections=tuple(dets),
        dropped=(),
        image_size=dets[0].image_size,
    )


def pose_error(A: Array, B: Array) -> tuple[float, float]:
    """(translation mm, rotation deg) between two 4x4 poses."""
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3])) * 1e3
    return dt, float(np.degrees(rotation_angle_rad(A[:3, :3], B[:3, :3])))


# --- ViSP Franka eye-in-hand ----------------------------------------------------------------


def _opencv_handeye(
    G: list[Array], C: list[Array], published: Array
) -> dict[str, tuple[float, float]]:
    """cv2.calibrateHandEye's Tsai and Park on "gripper2base" poses ``G`` and "target2cam" poses
    ``C`` (4x4 each): each one's (mm, deg) from ``published``."""
    cv: dict[str, tuple[float, float]] = {}
    for name, flag in (("tsai", cv2.CALIB_HAND_EYE_TSAI), ("park", cv2.CALIB_HAND_EYE_PARK)):
        R, t = cv2.calibrateHandEye(
            [g[:3, :3] for g in G],
            [g[:3, 3] for g in G],
            [c[:3, :3] for c in C],
            [c[:3, 3] for c in C],
            method=flag,
        )
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = R, np.asarray(t).ravel()
        cv[name] = pose_error(X, published)
    return cv


def _handeye_figures(
    s: Any, setup: Setup, C: list[Array], G: list[Array] | None = None
) -> dict[str, Any]:
    """Calwatch's hand-eye on the set ``s`` (a ``handeye_real.HandEyeSet``) against its published
    X, beside OpenCV's on the board poses ``C`` (and "gripper2base" ``G``: the robot poses when
    None), and ViSP's published mean residual."""
    exp = json.loads((DATA / s.name / "expected.json").read_text())
    published = s.published_X
    t0 = time.perf_counter()
    r = calibrate_handeye(s.T_base_ee, s.detections, s.camera, s.spec, setup=setup)
    elapsed = time.perf_counter() - t0
    return {
        "n_views": len(s.detections),
        "calwatch_method": r.method,
        "calwatch_rms_px": r.rms_px,
        "calwatch_err_mm_deg": pose_error(r.X, published),
        "calwatch_sigma_mm": r.sigma_translation_mm,
        "calwatch_sigma_deg": r.sigma_rotation_deg,
        "calwatch_initial_err_mm_deg": {e.method: pose_error(e.X, published) for e in r.initial},
        "opencv_err_mm_deg": _opencv_handeye(s.T_base_ee if G is None else G, C, published),
        "visp_residual_mm_deg": (
            exp["visp_mean_residual_translation_m"] * 1e3,
            exp["visp_mean_residual_rotation_deg"],
        ),
        "seconds": elapsed,
    }


def visp_eye_in_hand_figures() -> dict[str, Any]:
    """Hand-eye on ViSP's 8 Franka poses: Calwatch, cv2.calibrateHandEye, ViSP's published eMc."""
    from handeye_real import visp_eye_in_hand

    s = visp_eye_in_hand()
    C = [board_pose(det, s.spec, s.camera).T_camera_board for det in s.detections]
    return _handeye_figures(s, "eye-in-hand", C)


# --- ViSP Franka eye-to-hand (one AprilTag on the hand) -----------------------------------

#: A tag's corners as the four inner corners of a 3 x 3 ChArUco board of the tag's size:
#: ids 0, 1, 3, 2 are the tag's top-left, top-right, bottom-right, bottom-left (OpenCV order).
#: The board frame differs from the tag frame by a fixed transform, which only changes Z.
TAG_AS_BOARD_IDS = np.array([0, 1, 3, 2], dtype=np.int32)


def visp_eye_to_hand_figures() -> dict[str, Any]:
    """Eye-to-hand on ViSP's 8 Franka poses (tag 36h11 on the hand): Calwatch's detector and
    hand-eye, cv2.solvePnP + cv2.calibrateHandEye on the same corners, ViSP's published rMc."""
    from handeye_real import visp_eye_to_hand

    s = visp_eye_to_hand()
    cam, size = s.camera, s.spec.square_length_m
    # plain OpenCV: IPPE_SQUARE on the tag corners, calibrateHandEye with base->gripper given
    # as "gripper2base" (OpenCV's eye-to-hand recipe); it returns T_base_camera.
    obj = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], dtype=np.float64) * size / 2
    C = []
    for det in s.detections:  # the detection keeps its corners sorted by id: the tag's order
        px = det.corners_px[np.searchsorted(det.ids, TAG_AS_BOARD_IDS)]
        ok, rv, tv = cv2.solvePnP(obj, px, cam.K, cam.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            raise ValueError("solvePnP failed on a tag")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = cv2.Rodrigues(rv)[0], np.ravel(tv)
        C.append(T)
    return _handeye_figures(s, "eye-to-hand", C, [invert(T) for T in s.T_base_ee])


# --- Bouguet's stereo example -------------------------------------------------------------


def bouguet_stereo_figures() -> dict[str, Any]:
    """T_right_left (mm, rad) of Calwatch and cv2.stereoCalibrate against Bouguet's result."""
    d = DATA / "bouguet_stereo_example5"
    exp = json.loads((d / "expected.json").read_text())
    inner = tuple(exp["pattern_size_inner_corners"])
    spec = chessboard_spec((inner[0], inner[1]), exp["square_length_m"])
    left = [chessboard_detection(d / f"left{n}.jpg", (9, 6), 5) for n in exp["pairs"]]
    right = [chessboard_detection(d / f"right{n}.jpg", (9, 6), 5) for n in exp["pairs"]]
    # the stereo solve takes the cameras only: their uncertainty analyses are skipped for time
    cfg = intrinsics_config(outlier_floor_px=10.0, leave_out=False, cross_validate=False)
    t0 = time.perf_counter()
    cl = calibrate_intrinsics(_frames(left, exp["pairs"]), spec, "pinhole", config=cfg).camera
    cr = calibrate_intrinsics(_frames(right, exp["pairs"]), spec, "pinhole", config=cfg).camera
    s = stereo_calibrate(cl, cr, list(zip(left, right, strict=True)), spec)
    elapsed = time.perf_counter() - t0
    T_rl = invert(s.T_left_right)
    # plain OpenCV on the same corners: calibrateCamera per camera, then stereoCalibrate
    obj = [spec.corners_board()[det.ids].astype(np.float32) for det in left]
    lp = [det.corners_px.astype(np.float32) for det in left]
    rp = [det.corners_px.astype(np.float32) for det in right]
    size = left[0].image_size
    _, K1, D1, _, _ = cv2.calibrateCamera(obj, lp, size, None, None)
    _, K2, D2, _, _ = cv2.calibrateCamera(obj, rp, size, None, None)
    rms_cv, *_, R, T, _, _ = cv2.stereoCalibrate(
        obj, lp, rp, K1, D1, K2, D2, size, flags=cv2.CALIB_FIX_INTRINSIC
    )
    return {
        "n_pairs": s.n_pairs,
        "calwatch_T_mm": (T_rl[:3, 3] * 1e3).tolist(),
        "calwatch_om_rad": R_to_rvec(T_rl[:3, :3]).tolist(),
        "calwatch_baseline_mm": s.baseline_m * 1e3,
        "calwatch_rms_px": s.rms_px,
        "calwatch_sigma_t_mm": s.sigma_t_mm.tolist(),
        "calwatch_sigma_baseline_mm": s.sigma_baseline_mm,
        "calwatch_square_ratio": s.square.ratio,
        "calwatch_square_passed": s.square.passed,
        "opencv_T_mm": (np.asarray(T).ravel() * 1e3).tolist(),
        "opencv_om_rad": R_to_rvec(R).tolist(),
        "opencv_baseline_mm": float(np.linalg.norm(T)) * 1e3,
        "opencv_rms_px": float(rms_cv),
        "published_T_mm": exp["T_mm"],
        "published_T_pm_mm": exp["T_pm_mm"],
        "published_om_rad": exp["om_rad"],
        "published_om_pm_rad": exp["om_pm_rad"],
        "published_baseline_mm": float(np.linalg.norm(exp["T_mm"])),
        "seconds": elapsed,
    }


# --- ROS fisheye reference (image_pipeline pull request 439) --------------------------------


def ros_fisheye_figures() -> dict[str, Any]:
    """Fisheye intrinsics on the 24 ROS reference photos: Calwatch (its defaults, and with corner
    rejection and board warp off), cv2.fisheye.calibrate as upstream ran it, the published K, D.
    """
    d = DATA / "ros_fisheye_mono"
    exp = json.loads((d / "expected.json").read_text())
    inner = (exp["pattern_size_inner_corners"][0], exp["pattern_size_inner_corners"][1])
    spec = chessboard_spec(inner, 1.0)  # unit squares, as upstream: intrinsics do not depend on it
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_FAST_CHECK + cv2.CALIB_CB_NORMALIZE_IMAGE
    dets = [chessboard_detection(d / n, inner, 3, 0.1, flags) for n in exp["images"]]
    frames = _frames(dets, exp["images"])
    t0 = time.perf_counter()
    r = calibrate_intrinsics(
        frames, spec, "fisheye", config=IntrinsicsConfig(outlier_floor_px=10.0)
    )
    elapsed = time.perf_counter() - t0
    plain = calibrate_intrinsics(
        frames,
        spec,
        "fisheye",
        config=intrinsics_config(
            outlier_floor_px=10.0,
            corner_outlier_k=0.0,
            fit_board_warp=False,
            leave_out=False,  # neither changes the estimate; they only cost time
            cross_validate=False,
        ),
    )
    obj = [spec.corners_board()[det.ids].reshape(1, -1, 3) for det in dets]
    img = [det.corners_px.reshape(1, -1, 2) for det in dets]
    rms_cv, K, D, _, _ = cv2.fisheye.calibrate(
        obj,
        img,
        dets[0].image_size,
        np.zeros((3, 3)),
        np.zeros((4, 1)),
        flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC
        + cv2.fisheye.CALIB_CHECK_COND
        + cv2.fisheye.CALIB_FIX_SKEW,
        criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-6),
    )
    return {
        "n_views": len(r.names),
        "calwatch": _fxfycxcy(r.camera.K),
        "calwatch_dist": r.camera.dist.tolist(),
        "calwatch_rms_px": r.rms_px,
        "calwatch_sigma_fx_px": r.std_devs["fx"],
        "calwatch_outlier_corners": int(getattr(r, "n_outlier_corners", 0)),
        "n_corners": int(sum(len(det.ids) for det in dets)),
        "calwatch_plain": _fxfycxcy(plain.camera.K),
        "calwatch_plain_rms_px": plain.rms_px,
        "opencv": _fxfycxcy(np.asarray(K)),
        "opencv_dist": np.asarray(D).ravel().tolist(),
        "opencv_rms_px": float(rms_cv),
        "published": [exp["fx"], exp["fy"], exp["cx"], exp["cy"]],
        "published_dist": exp["dist_k1_k2_k3_k4"],
        "seconds": elapsed,
    }


# --- ROS fisheye stereo pair (image_pipeline pull request 439) -----------------------------


def _same_board_orientation(left: CharucoDetection, right: CharucoDetection) -> CharucoDetection:
    """``right`` with its corners reversed when its board runs the other way from ``left``'s.

    A chessboard with an even number of inner corners both ways looks the same turned by 180
    deg, so findChessboardCorners may start from opposite corners in the two images of a pair;
    the cameras of this rig are nearly parallel, so the first-to-last-corner directions agree
    when the orderings do.
    """
    dl = left.corners_px[-1] - left.corners_px[0]
    dr = right.corners_px[-1] - right.corners_px[0]
    if float(np.dot(dl, dr)) >= 0:
        return right
    return CharucoDetection(
        ids=right.ids,
        corners_px=right.corners_px[::-1].copy(),
        n_markers=0,
        image_size=right.image_size,
    )


def ros_fisheye_stereo_figures() -> dict[str, Any]:
    """Rotation and baseline direction of a fisheye pair: Calwatch, cv2.fisheye.stereoCalibrate
    and the ROS tool's published rectification (its square size was not recorded)."""
    d = DATA / "ros_fisheye_stereo"
    exp = json.loads((d / "expected.json").read_text())
    inner = (exp["pattern_size_inner_corners"][0], exp["pattern_size_inner_corners"][1])
    spec = chessboard_spec(inner, 1.0)  # baseline comes out in squares
    left, right, flipped = [], [], 0
    for n in exp["pairs"]:
        lt = chessboard_detection(d / f"left-{n}.png", inner, 5)
        rt0 = chessboard_detection(d / f"right-{n}.png", inner, 5)
        rt = _same_board_orientation(lt, rt0)
        flipped += rt is not rt0
        left.append(lt)
        right.append(rt)
    cfg = intrinsics_config(outlier_floor_px=10.0, leave_out=False, cross_validate=False)
    t0 = time.perf_counter()
    cl = calibrate_intrinsics(_frames(left, exp["pairs"]), spec, "fisheye", config=cfg).camera
    cr = calibrate_intrinsics(_frames(right, exp["pairs"]), spec, "fisheye", config=cfg).camera
    s = stereo_calibrate(cl, cr, list(zip(left, right, strict=True)), spec)
    elapsed = time.perf_counter() - t0
    T_rl = invert(s.T_left_right)
    # plain OpenCV: fisheye.calibrate per camera, then fisheye.stereoCalibrate, intrinsics fixed
    obj = [spec.corners_board()[det.ids].reshape(1, -1, 3) for det in left]
    lp = [det.corners_px.reshape(1, -1, 2) for det in left]
    rp = [det.corners_px.reshape(1, -1, 2) for det in right]
    size = left[0].image_size
    fl = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC + cv2.fisheye.CALIB_FIX_SKEW
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-9)
    _, K1, D1, _, _ = cv2.fisheye.calibrate(
        obj, lp, size, np.zeros((3, 3)), np.zeros((4, 1)), flags=fl, criteria=crit
    )
    _, K2, D2, _, _ = cv2.fisheye.calibrate(
        obj, rp, size, np.zeros((3, 3)), np.zeros((4, 1)), flags=fl, criteria=crit
    )
    rms_cv, _, _, _, _, R_cv, T_cv = cv2.fisheye.stereoCalibrate(
        obj, lp, rp, K1, D1, K2, D2, size, flags=cv2.fisheye.CALIB_FIX_INTRINSIC, criteria=crit
    )[:7]
    R1, R2 = np.array(exp["R1_left"]), np.array(exp["R2_right"])
    R_pub = R2.T @ R1  # stereoRectify: R1 X_left and R2 X_right share the rectified frame
    t_pub = R2.T @ np.array([exp["Tx_rectified"], 0.0, 0.0])

    def direction_deg(t: Any) -> float:
        u = np.asarray(t, dtype=np.float64).ravel()
        c = float(np.dot(u / np.linalg.norm(u), t_pub / np.linalg.norm(t_pub)))
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))

    return {
        "n_pairs": s.n_pairs,
        "flipped_right": flipped,
        "calwatch_rot_err_deg": float(np.degrees(rotation_angle_rad(T_rl[:3, :3], R_pub))),
        "calwatch_dir_err_deg": direction_deg(T_rl[:3, 3]),
        "calwatch_sigma_r_deg": float(np.linalg.norm(s.sigma_r_deg)),
        "calwatch_baseline_squares": s.baseline_m,  # square 1.0
        "calwatch_rms_px": s.rms_px,
        "calwatch_warnings": list(s.warnings),
        "opencv_rot_err_deg": float(np.degrees(rotation_angle_rad(np.asarray(R_cv), R_pub))),
        "opencv_dir_err_deg": direction_deg(T_cv),
        "opencv_baseline_squares": float(np.linalg.norm(T_cv)),
        "opencv_rms_px": float(rms_cv),
        "published_om_rad": R_to_rvec(R_pub).tolist(),
        "published_baseline": abs(exp["Tx_rectified"]),
        "seconds": elapsed,
    }


# --- OpenCV's left chessboard images (../shared, when present) ------------------------------


def opencv_left_intrinsics_figures() -> dict[str, Any]:
    """fx, fy, cx, cy, rms on OpenCV's 13 left images: Calwatch, calibrateCamera, published."""
    d = SHARED / "opencv_chessboard_stereo"
    exp = json.loads((d / "expected.json").read_text())
    spec = chessboard_spec((9, 6), 1.0)
    dets = [chessboard_detection(d / n, (9, 6), 5) for n in exp["images"]]
    r = calibrate_intrinsics(
        _frames(dets, exp["images"]),
        spec,
        "pinhole",
        config=IntrinsicsConfig(outlier_floor_px=10.0),
    )
    obj = [spec.corners_board()[det.ids].astype(np.float32) for det in dets]
    img = [det.corners_px.astype(np.float32) for det in dets]
    rms_cv, K, _, _, _ = cv2.calibrateCamera(obj, img, dets[0].image_size, None, None)
    Kp = np.array(exp["camera_matrix"])
    return {
        "calwatch": [*_fxfycxcy(r.camera.K), r.rms_px],
        "opencv": [*_fxfycxcy(np.asarray(K)), float(rms_cv)],
        "published": [*_fxfycxcy(Kp), exp["rms"]],
    }


def _fxfycxcy(K: Array) -> list[float]:
    return [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]


def _fmt(v: Any, nd: int = 2) -> str:
    return ", ".join(f"{x:.{nd}f}" for x in v)


def main() -> None:
    """Print the README table's rows (markdown) from fresh runs."""
    rows = []
    h = visp_eye_in_hand_figures()
    cw, cs = h["calwatch_err_mm_deg"], (h["calwatch_sigma_mm"], h["calwatch_sigma_deg"])
    rows.append(
        "| `visp_franka_eye_in_hand` (ViSP, 8 views, chessboard 9x6, factory pinhole) | "
        "T_ee_camera vs ViSP's published eMc (mm / deg) | "
        f"{cw[0]:.2f} / {cw[1]:.2f} (refined, rms {h['calwatch_rms_px']:.2f} px; "
        f"claimed 1-sigma {cs[0]:.2f} / {cs[1]:.2f}) | "
        f"Tsai {h['opencv_err_mm_deg']['tsai'][0]:.2f} / {h['opencv_err_mm_deg']['tsai'][1]:.2f}"
        f", Park {h['opencv_err_mm_deg']['park'][0]:.2f} / "
        f"{h['opencv_err_mm_deg']['park'][1]:.2f} | 0 / 0 (ViSP's own residual "
        f"{h['visp_residual_mm_deg'][0]:.2f} / {h['visp_residual_mm_deg'][1]:.2f}) |"
    )
    e = visp_eye_to_hand_figures()
    ew, es = e["calwatch_err_mm_deg"], (e["calwatch_sigma_mm"], e["calwatch_sigma_deg"])
    rows.append(
        "| `visp_franka_eye_to_hand` (ViSP, 8 views, one 48 mm tag36h11, factory pinhole) | "
        "T_base_camera vs ViSP's published rMc (mm / deg) | "
        f"{ew[0]:.2f} / {ew[1]:.2f} (refined, rms {e['calwatch_rms_px']:.2f} px; "
        f"claimed 1-sigma {es[0]:.2f} / {es[1]:.2f}) | "
        f"Tsai {e['opencv_err_mm_deg']['tsai'][0]:.2f} / {e['opencv_err_mm_deg']['tsai'][1]:.2f}"
        f", Park {e['opencv_err_mm_deg']['park'][0]:.2f} / "
        f"{e['opencv_err_mm_deg']['park'][1]:.2f} | 0 / 0 (ViSP's own residual "
        f"{e['visp_residual_mm_deg'][0]:.2f} / {e['visp_residual_mm_deg'][1]:.2f}) |"
    )
    s = bouguet_stereo_figures()
    rows.append(
        f"| `bouguet_stereo_example5` ({s['n_pairs']} pairs, chessboard 9x6, 30 mm) | "
        "T_right_left (mm); baseline (mm); rms (px) | "
        f"({_fmt(s['calwatch_T_mm'], 3)}); {s['calwatch_baseline_mm']:.3f}; "
        f"{s['calwatch_rms_px']:.3f} | ({_fmt(s['opencv_T_mm'], 3)}); "
        f"{s['opencv_baseline_mm']:.3f}; {s['opencv_rms_px']:.3f} | "
        f"({_fmt(s['published_T_mm'], 3)}) +- ({_fmt(s['published_T_pm_mm'], 3)}); "
        f"{s['published_baseline_mm']:.3f}; 14 pairs |"
    )
    rows.append(
        "| same | om of T_right_left (rad) | "
        f"({_fmt(s['calwatch_om_rad'], 5)}) | ({_fmt(s['opencv_om_rad'], 5)}) | "
        f"({_fmt(s['published_om_rad'], 5)}) +- ({_fmt(s['published_om_pm_rad'], 5)}) |"
    )
    f = ros_fisheye_figures()
    rows.append(
        f"| `ros_fisheye_mono` ({f['n_views']} views, chessboard 6x8, fisheye) | fx, fy, cx, cy (px);"
        f" rms (px) | {_fmt(f['calwatch'])}; {f['calwatch_rms_px']:.3f} (defaults: "
        f"{f['calwatch_outlier_corners']} of {f['n_corners']} corners left out, 1-sigma fx "
        f"{f['calwatch_sigma_fx_px']:.2f}); without corner rejection and warp: "
        f"{_fmt(f['calwatch_plain'])}; {f['calwatch_plain_rms_px']:.3f} | "
        f"{_fmt(f['opencv'])}; {f['opencv_rms_px']:.3f} | {_fmt(f['published'])}; not recorded |"
    )
    g = ros_fisheye_stereo_figures()
    rows.append(
        f"| `ros_fisheye_stereo` ({g['n_pairs']} pairs, chessboard 6x8, fisheye + fisheye) | "
        "rotation; baseline direction: distance from the published (deg); baseline (squares); "
        f"rms (px) | {g['calwatch_rot_err_deg']:.2f} (1-sigma {g['calwatch_sigma_r_deg']:.2f}); "
        f"{g['calwatch_dir_err_deg']:.2f}; {g['calwatch_baseline_squares']:.3f}; "
        f"{g['calwatch_rms_px']:.2f} | {g['opencv_rot_err_deg']:.2f}; "
        f"{g['opencv_dir_err_deg']:.2f}; {g['opencv_baseline_squares']:.3f}; "
        f"{g['opencv_rms_px']:.2f} | 0; 0; {g['published_baseline']:.5f} in the unrecorded "
        "square's unit |"
    )
    if (SHARED / "opencv_chessboard_stereo").is_dir():
        o = opencv_left_intrinsics_figures()
        rows.append(
            "| `../shared/.../opencv_chessboard_stereo` left (13 views) | fx, fy, cx, cy (px); "
            f"rms (px) | {_fmt(o['calwatch'][:4])}; {o['calwatch'][4]:.4f} | "
            f"{_fmt(o['opencv'][:4])}; {o['opencv'][4]:.4f} | "
            f"{_fmt(o['published'][:4])}; {o['published'][4]:.4f} |"
        )
    print("| set | figure | Calwatch | plain OpenCV, same detections | published |")
    print("| --- | --- | --- | --- | --- |")
    for row in rows:
        print(row)
    print(
        f"(hand-eye solve {h['seconds']:.1f} s, stereo solve {s['seconds']:.1f} s)", file=sys.stderr
    )


if __name__ == "__main__":
    main()
