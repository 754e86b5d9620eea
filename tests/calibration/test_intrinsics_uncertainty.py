"""Intrinsics refinement and honest uncertainty: per-corner outliers, the board-warp term,
projection uncertainty with the aligning rotation removed, the two-halves cross-validation, and
1-sigma against the spread over seeds (rendered captures) and the leave-views-out spread (real
sets)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from calib_sim import (
    INTRINSICS_SPEC,
    detectable_corners,
    intrinsics_capture_poses,
    render_setup,
    synthetic_intrinsics_detections,
)

from service.calibration.intrinsics import (
    InitialSolveFailed,
    IntrinsicsConfig,
    IntrinsicsResult,
    calibrate_intrinsics,
)
from service.calibration.intrinsics_refine import groups_of, warp_basis
from service.calibration.intrinsics_uncertainty import (
    image_grid,
    projection_covariance,
    projection_diff_px,
)
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, CharucoFrames, detect_frames
from service.vision.targets import CharucoSpec

ROOT = Path(__file__).resolve().parents[2]
SHARED_REAL = ROOT / ".." / "shared" / "data" / "real"
TESTS_REAL = ROOT / "tests" / "data" / "real"
SIZE = (1280, 720)
NOISE_PX = 0.2
CORE = ("fx", "fy", "cx", "cy")


def _frames(dets: list[CharucoDetection], size: tuple[int, int] = SIZE) -> CharucoFrames:
    return CharucoFrames(
        indices=tuple(range(len(dets))),
        names=tuple(f"v{i}" for i in range(len(dets))),
        detections=tuple(dets),
        dropped=(),
        image_size=size,
    )


_CACHE: dict[object, object] = {}


@pytest.fixture(scope="module", autouse=True)
def _drop_cache() -> Iterator[None]:
    yield
    _CACHE.clear()


def _rendered() -> tuple[list[CharucoDetection], CameraModel]:
    """The rendered 20-view pinhole capture's detections (as detected) and the true lens."""
    if "rendered" not in _CACHE:
        v = render_setup(
            "eye-to-hand",
            1,
            model="pinhole",
            spec=INTRINSICS_SPEC,
            size=SIZE,
            intrinsics_capture=True,
        )
        _CACHE["rendered"] = (v.detections(), v.camera)
    return _CACHE["rendered"]  # type: ignore[return-value]


def _truth_rms_px(true_cam: CameraModel, est: CameraModel) -> float:
    g = image_grid(SIZE[0], SIZE[1])
    return float(np.sqrt(np.mean(projection_diff_px(est, true_cam, g) ** 2)))


def test_corner_outliers_are_left_out_and_the_lens_survives_them() -> None:
    """40 corners of the rendered capture moved 1.5-4 px (a detector's occasional bad corner):
    the refinement leaves out at least 38 of them and at most 0.5 % of the good ones, and the
    lens stays within 0.02 px rms of the clean solve over the image; without the rejection
    (``corner_outlier_k=0``, OpenCV's least squares) it moves by more (measured 0.11 vs
    0.004 px)."""
    dets, cam = _rendered()
    rng = np.random.default_rng(7)
    bad: list[np.ndarray] = []
    moved = []
    for v, d in enumerate(dets):
        pick = np.zeros(d.n_corners, dtype=bool)
        if v % 2 == 0:
            pick[rng.choice(d.n_corners, 4, replace=False)] = True
        shift = rng.normal(size=(d.n_corners, 2))
        shift *= rng.uniform(1.5, 4.0, size=(d.n_corners, 1)) / np.linalg.norm(
            shift, axis=1, keepdims=True
        )
        moved.append(
            CharucoDetection(
                ids=d.ids,
                corners_px=d.corners_px + shift * pick[:, None],
                n_markers=d.n_markers,
                image_size=d.image_size,
            )
        )
        bad.append(pick)
    n_bad = int(sum(b.sum() for b in bad))
    assert n_bad == 40
    cfg = IntrinsicsConfig(cross_validate=False, leave_out=False)
    clean = calibrate_intrinsics(_frames(dets), INTRINSICS_SPEC, "pinhole", config=cfg)
    r = calibrate_intrinsics(_frames(moved), INTRINSICS_SPEC, "pinhole", config=cfg)
    plain = calibrate_intrinsics(
        _frames(moved),
        INTRINSICS_SPEC,
        "pinhole",
        config=IntrinsicsConfig(
            cross_validate=False, leave_out=False, corner_outlier_k=0, fit_board_warp=False
        ),
    )
    assert not r.rejected
    caught = sum(int((o & b).sum()) for o, b in zip(r.outlier_corners, bad, strict=True))
    # the renderer's own poor corners (measured: 1.1 % of the clean capture's) are left out in
    # both solves; beyond those, at most 0.5 % of the untouched corners are
    false = sum(
        int((o & ~b & ~c).sum())
        for o, b, c in zip(r.outlier_corners, bad, clean.outlier_corners, strict=True)
    )
    n_good = sum(d.n_corners for d in dets) - n_bad
    assert caught >= 38, caught
    assert false <= 0.005 * n_good, false
    assert clean.n_outlier_corners < 0.02 * n_good, clean.n_outlier_corners
    g = image_grid(SIZE[0], SIZE[1])
    d_ref = float(np.sqrt(np.mean(projection_diff_px(r.camera, clean.camera, g) ** 2)))
    d_plain = float(np.sqrt(np.mean(projection_diff_px(plain.camera, clean.camera, g) ** 2)))
    assert d_ref < 0.02, d_ref
    assert d_plain > 2 * d_ref, (d_plain, d_ref)
    assert r.to_json()["outlier_corners"] == r.n_outlier_corners >= caught
    assert _truth_rms_px(cam, r.camera) < 0.05


def _bent_board(
    seed: int, warp_m: tuple[float, float]
) -> tuple[list[CharucoDetection], CameraModel]:
    """The capture of ``seed`` (``calib_sim.intrinsics_capture_poses``) of a board bent by
    ``warp_m`` (mrcal's two-parameter deflection, ``intrinsics_refine.warp_basis``): its
    detectable corners' true projections plus 0.2 px noise. The renderer draws flat boards
    only, so this one is projected, as ``calib_sim.synthetic_intrinsics_detections`` does."""
    dets_flat, cam = synthetic_intrinsics_detections(seed, "pinhole", SIZE, NOISE_PX)
    obj = INTRINSICS_SPEC.corners_board()
    c = obj
    extent = (c[:, 0].min(), c[:, 0].max(), c[:, 1].min(), c[:, 1].max())
    bent = obj.copy()
    bent[:, 2] += warp_basis(obj, extent) @ np.asarray(warp_m)
    rng = np.random.default_rng([seed, 97])
    dets = []
    for T in intrinsics_capture_poses(seed, "pinhole", SIZE):
        ok = detectable_corners(cam, INTRINSICS_SPEC, T)
        px = cam.project(bent[ok] @ T[:3, :3].T + T[:3, 3])
        dets.append(
            CharucoDetection(
                ids=np.flatnonzero(ok).astype(np.int32),
                corners_px=px + rng.normal(size=px.shape) * NOISE_PX,
                n_markers=0,
                image_size=SIZE,
            )
        )
    assert len(dets) == len(dets_flat)
    return dets, cam


def test_board_warp_is_measured_in_mm_and_kept_only_when_real() -> None:
    """A board bent 1.5 mm along x and 0.8 mm along y: the warp is kept (Wald test p < 1e-3),
    measured within 0.1 mm and 3 of its own sigma, and the lens is as good as on a flat board
    (within 0.05 px rms of the truth over the image; plain OpenCV, blind to the bend, is off by
    more). The rendered flat board: the warp is fitted, found consistent with 0 and held
    flat."""
    dets, cam = _bent_board(1, (0.0015, 0.0008))
    cfg = IntrinsicsConfig(cross_validate=False)
    r = calibrate_intrinsics(_frames(dets), INTRINSICS_SPEC, "pinhole", config=cfg)
    w = r.board_warp
    assert w["used"] and w["p_value"] < 1e-3
    for got, want, sig in zip(w["fitted_mm"], (1.5, 0.8), w["sigma_mm"], strict=True):
        assert abs(got - want) < 0.1 and abs(got - want) < 3 * sig + 1e-6, w
    plain = calibrate_intrinsics(
        _frames(dets),
        INTRINSICS_SPEC,
        "pinhole",
        config=IntrinsicsConfig(cross_validate=False, fit_board_warp=False),
    )
    e_warp, e_plain = _truth_rms_px(cam, r.camera), _truth_rms_px(cam, plain.camera)
    assert e_warp < 0.05 and e_plain > 2 * e_warp, (e_warp, e_plain)
    flat_dets, _ = _rendered()
    flat = calibrate_intrinsics(_frames(flat_dets), INTRINSICS_SPEC, "pinhole", config=cfg)
    assert not flat.board_warp["used"] and flat.board_warp["p_value"] >= 1e-3
    assert all(abs(x) < 0.05 for x in flat.board_warp["fitted_mm"])


SEEDS = (1, 2, 3)


def _seed_solve(model: str, seed: int) -> tuple[CameraModel, IntrinsicsResult]:
    key = ("seed", model, seed)
    if key not in _CACHE:
        dets, cam = synthetic_intrinsics_detections(seed, model, SIZE, NOISE_PX)
        r = calibrate_intrinsics(
            _frames(dets), INTRINSICS_SPEC, model, config=IntrinsicsConfig(cross_validate=False)
        )
        _CACHE[key] = (cam, r)
    return _CACHE[key]  # type: ignore[return-value]


def test_sigma_matches_the_spread_over_seeds() -> None:
    """On captures with nothing unmodelled (seeds 1-3 of each lens: true projections plus 0.2 px
    noise) the reported 1-sigma is what the errors are, pooled over the three lenses: the rms over
    seeds and parameters of error / sigma for fx, fy, cx, cy lies within x1.5 of 1, and so does
    the rms projection error over the image (rotation removed) against its predicted rms (the
    projection covariance). Measured: seeds 1-3 z 0.83, projection 0.77; seeds 1-5 z 0.81,
    projection 0.87 (3 seeds keep the test at 9 solves). Pooled because one lens's seeds scatter
    too much: its projection error is dominated by one or two directions (measured per lens over
    seeds 1-5, z 0.77 / 0.76 / 0.89 and projection 1.06 / 0.67 / 0.64 for pinhole / rational /
    fisheye)."""
    z, err2, pred2 = [], [], []
    g = image_grid(SIZE[0], SIZE[1])
    for model in ("pinhole", "rational", "fisheye"):
        for seed in SEEDS:
            cam, r = _seed_solve(model, seed)
            est = r.camera
            truth = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}
            got = {"fx": est.fx, "fy": est.fy, "cx": est.cx, "cy": est.cy}
            z += [(got[k] - truth[k]) / r.std_devs[k] for k in CORE]
            err2.append(np.mean(projection_diff_px(est, cam, g) ** 2))
            C = projection_covariance(est, r.covariance, g)
            pred2.append(np.mean(np.trace(C, axis1=1, axis2=2)))
    z_rms = float(np.sqrt(np.mean(np.square(z))))
    proj = float(np.sqrt(np.mean(err2) / np.mean(pred2)))
    assert 1 / 1.5 < z_rms < 1.5, z_rms
    assert 1 / 1.5 < proj < 1.5, proj


def test_projection_uncertainty_is_reported_at_any_pixel() -> None:
    """``projection_sigma_px`` at any pixel (worst direction, rotation removed): smallest near
    the centre, larger toward the corners, finite everywhere; the JSON gives the centre and
    image-corner figures."""
    est = _seed_solve("pinhole", 1)[1].camera
    r = _seed_solve("pinhole", 1)[1]
    px = np.array([[est.cx, est.cy], [0.0, 0.0], [1279.0, 719.0], [640.0, 10.0]])
    s = r.projection_sigma_px(px)
    assert s.shape == (4,) and np.all(np.isfinite(s)) and np.all(s > 0)
    assert s[0] < s[1] and s[0] < s[2]
    doc = r.to_json()["projection_sigma_px"]
    assert doc["centre"] == pytest.approx(s[0])
    assert doc["image_corners_max"] >= max(s[1], s[2]) - 1e-12
    assert doc["image_corners_max"] < 0.5


def test_cross_validation_reads_without_truth() -> None:
    """The two halves of the rendered capture (even and odd views) agree within their own
    uncertainty (ratio of the rms difference to its prediction at most 2, no warning); halves
    calibrated against another lens's view set would not (the fisheye's half against the
    pinhole's: the difference is many pixels)."""
    dets, _ = _rendered()
    r = calibrate_intrinsics(_frames(dets), INTRINSICS_SPEC, "pinhole")
    cv = r.cross_validation
    assert cv is not None and cv.n_views == (10, 10)
    assert 0 < cv.rms_px < 0.1 and cv.ratio <= 2.0
    assert not any("cross-validation" in w for w in r.warnings)
    doc = r.to_json()["cross_validation"]
    assert doc["ratio"] == pytest.approx(cv.ratio) and "agree" in doc["verdict"]
    few = calibrate_intrinsics(_frames(dets[:6]), INTRINSICS_SPEC, "pinhole")
    assert few.cross_validation is None
    assert "needs at least 8" in few.to_json()["cross_validation"]["skipped"]


def _leave_out_spread(
    frames: CharucoFrames, spec: CharucoSpec, model: str, r: IntrinsicsResult
) -> dict[str, float]:
    """The leave-views-out spread measured by re-calibrating from scratch (OpenCV's solve and the
    refinement) without each group of ``groups_of`` in turn: the grouped jackknife 1-sigma of
    each parameter. A subset on which OpenCV's initial solve fails (InitialSolveFailed: on the
    ROS fisheye stereo left camera, one group of 12 views, cv2.fisheye.calibrate 'Too few image
    points can be undistorted to estimate the initial pose') is left out of the reference, the
    jackknife taken over the groups that solve; at most one group may fail."""
    M = len(frames.detections)
    sub = IntrinsicsConfig(
        min_views=3, cross_validate=False, leave_out=False, outlier_floor_px=10.0
    )
    thetas = []
    failed = 0
    for g in groups_of(M):
        keep = [i for i in range(M) if i not in set(g.tolist())]
        f = CharucoFrames(
            indices=tuple(frames.indices[i] for i in keep),
            names=tuple(frames.names[i] for i in keep),
            detections=tuple(frames.detections[i] for i in keep),
            dropped=(),
            image_size=frames.image_size,
        )
        try:
            e = calibrate_intrinsics(f, spec, model, config=sub).camera  # type: ignore[arg-type]
        except InitialSolveFailed:
            failed += 1
            continue
        thetas.append([e.fx, e.fy, e.cx, e.cy, *e.dist])
    assert failed <= 1, f"{failed} leave-out subsets failed OpenCV's initial solve"
    T = np.array(thetas)
    G = len(T)
    sd = np.sqrt((G - 1) / G * np.sum((T - T.mean(axis=0)) ** 2, axis=0))
    return dict(zip(r.std_devs, sd, strict=True))


def _real_sets() -> list[tuple[str, str]]:
    """(name, model) of every real intrinsics set present: the shared ChArUco sets, and those
    of ``tests/data/real`` (chessboards, detected as ``real_sets`` does)."""
    sets = []
    if (SHARED_REAL / "opencv_charuco_tutorial").is_dir():
        sets.append(("opencv_charuco_tutorial", "pinhole"))
    if (SHARED_REAL / "industrial_calibration_charuco_handeye" / "images").is_dir():
        sets.append(("industrial_calibration_charuco_handeye", "pinhole"))
    # (the shared opencv_chessboard_stereo left images are Bouguet's left images: not repeated)
    if (TESTS_REAL / "bouguet_stereo_example5").is_dir():
        sets += [
            ("bouguet_stereo_example5_left", "pinhole"),
            ("bouguet_stereo_example5_right", "pinhole"),
        ]
    if (TESTS_REAL / "ros_fisheye_mono").is_dir():
        sets.append(("ros_fisheye_mono", "fisheye"))
    if (TESTS_REAL / "ros_fisheye_stereo").is_dir():
        sets += [("ros_fisheye_stereo_left", "fisheye"), ("ros_fisheye_stereo_right", "fisheye")]
    return sets


def _charuco(name: str) -> tuple[CharucoFrames, CharucoSpec]:
    if name == "opencv_charuco_tutorial":
        spec = CharucoSpec(
            squares_x=5,
            squares_y=7,
            square_length_m=0.04,
            marker_length_m=0.02,
            dictionary="DICT_6X6_250",
        )
        paths = [SHARED_REAL / name / f"img_0{i}.jpg" for i in range(4)]
    else:
        spec = CharucoSpec(
            squares_x=5,
            squares_y=7,
            square_length_m=0.036195,
            marker_length_m=0.018256,
            dictionary="DICT_6X6_250",
        )
        paths = [SHARED_REAL / name / "images" / f"{i}.png" for i in range(16)]
    imgs = [cv2.imread(str(p)) for p in paths]
    return detect_frames(imgs, spec, names=[p.name for p in paths]), spec


def _chessboard(name: str) -> tuple[CharucoFrames, CharucoSpec]:
    import json

    from real_sets import chessboard_detection, chessboard_spec

    if name.startswith("bouguet"):
        d = TESTS_REAL / "bouguet_stereo_example5"
        exp = json.loads((d / "expected.json").read_text())
        side = name.rsplit("_", 1)[1]
        files, inner, win, flags = [f"{side}{n}.jpg" for n in exp["pairs"]], (9, 6), 5, None
    elif name.startswith("ros_fisheye_stereo"):
        d = TESTS_REAL / "ros_fisheye_stereo"
        exp = json.loads((d / "expected.json").read_text())
        side = name.rsplit("_", 1)[1]
        files, inner, win, flags = [f"{side}-{n}.png" for n in exp["pairs"]], (6, 8), 5, None
    else:
        d = TESTS_REAL / "ros_fisheye_mono"
        exp = json.loads((d / "expected.json").read_text())
        files, inner, win = list(exp["images"]), (6, 8), 3
        flags = (
            cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_FAST_CHECK + cv2.CALIB_CB_NORMALIZE_IMAGE
        )
    dets = [
        chessboard_detection(d / f, inner, win, 0.1, *((flags,) if flags is not None else ()))
        for f in files
    ]
    frames = CharucoFrames(
        indices=tuple(range(len(dets))),
        names=tuple(files),
        detections=tuple(dets),
        dropped=(),
        image_size=dets[0].image_size,
    )
    return frames, chessboard_spec(inner, 1.0)


REAL_SETS = _real_sets()

#: what does not hold yet, measured (nothing now)
_XFAIL: dict[str, str] = {}


def _real_params() -> list[object]:
    if not REAL_SETS:
        return [("none", "pinhole")]
    return [
        pytest.param(n, m, marks=pytest.mark.xfail(strict=True, reason=_XFAIL[n]))
        if n in _XFAIL
        else (n, m)
        for n, m in REAL_SETS
    ]


@pytest.mark.skipif(
    not REAL_SETS, reason=f"no real data sets: neither {SHARED_REAL} nor {TESTS_REAL} is present"
)
@pytest.mark.parametrize("name,model", _real_params())
def test_sigma_is_within_2x_of_the_leave_out_spread_on_real_sets(name: str, model: str) -> None:
    """On each real set the reported 1-sigma of every intrinsic parameter is within x2 of the
    leave-views-out spread measured by re-calibrating from scratch (OpenCV's solve and the
    refinement, without each group of views in turn). Measured ratios: tutorial (4 views)
    0.57-1.05 (fx 1-sigma 75 px: with 4 views, leaving one out moves the focal length by tens of
    px); industrial (14 views) 0.76-1.36; Bouguet's left and right (13 views each) 0.76-1.03;
    ROS fisheye (24 views) 0.53-0.96; ROS fisheye stereo (12 views) left 1.01-1.70 (the
    reference over the 9 of 10 groups whose from-scratch solve starts), right 0.83-1.05."""
    if name in ("opencv_charuco_tutorial", "industrial_calibration_charuco_handeye"):
        frames, spec = _charuco(name)
    else:
        frames, spec = _chessboard(name)
    cfg = IntrinsicsConfig(min_views=4, cross_validate=False, outlier_floor_px=10.0)
    r = calibrate_intrinsics(frames, spec, model, config=cfg)  # type: ignore[arg-type]
    assert r.std_devs_leave_out is not None
    spread = _leave_out_spread(frames, spec, model, r)
    ratios = {k: round(r.std_devs[k] / spread[k], 3) for k in r.std_devs}
    print(name, ratios)
    assert all(0.5 <= v <= 2.0 for v in ratios.values()), ratios
