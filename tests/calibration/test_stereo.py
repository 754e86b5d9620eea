"""Stereo for every model pair, the square-length check's own tolerance, honest 1-sigma.

Rendered pairs (``stereo_sim``: a 6 cm pair at 640x360, 12 pairs, exact intrinsics), the real
OpenCV sample pairs (``../shared/data/real/opencv_chessboard_stereo``), the same pairs as
Bouguet's stereo example with his published result (``tests/data/real/bouguet_stereo_example5``)
and the ROS fisheye pair (``tests/data/real/ros_fisheye_stereo``), loaded by ``stereo_real``.
"""

from __future__ import annotations

import dataclasses
import itertools
import json

import cv2
import numpy as np
import pytest
from stereo_real import DATA, SETS, StereoSet
from stereo_sim import MODEL_PAIRS, RenderedPairs, render_pairs

from service.calibration.stereo import stereo_calibrate
from service.calibration.stereo_check import square_length_check
from service.calibration.stereo_solve import pose_delta
from service.errors import BadInput
from service.geometry import invert, make_T, rotation_angle_rad


@pytest.fixture(scope="module", params=MODEL_PAIRS, ids=lambda p: "+".join(p))
def rendered(request: pytest.FixtureRequest) -> RenderedPairs:
    lm, rm = request.param
    return render_pairs(lm, rm, 7)


@pytest.fixture(scope="module")
def mixed() -> RenderedPairs:
    """The issue's pair: pinhole left, rational right."""
    return render_pairs("pinhole", "rational", 3)


def _err_mm_deg(T_true: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    d = pose_delta(T_true, T)
    return float(np.linalg.norm(d[:3])) * 1000, float(np.degrees(np.linalg.norm(d[3:])))


def test_every_model_pair_is_solved_to_the_rendered_noise(rendered: RenderedPairs) -> None:
    rp = rendered
    r = stereo_calibrate(rp.left, rp.right, rp.pairs, rp.spec)
    dt_mm, dr_deg = _err_mm_deg(rp.T_left_right, r.T_left_right)
    assert dt_mm < 0.3 and dr_deg < 0.03, (dt_mm, dr_deg)
    noise = rp.corner_error_rms_px()
    assert abs(r.rms_px / noise - 1) < 0.2, (r.rms_px, noise)
    # a pair counts when both cameras see 6 corners (the fisheye's rim views may not)
    usable = [i for i, (a, b) in enumerate(rp.pairs) if min(a.n_corners, b.n_corners) >= 6]
    assert r.used_pairs == tuple(usable) and len(usable) >= 9
    assert r.leave_out_groups == r.n_pairs == len(usable)
    assert r.square.passed, r.square.diagnosis
    # the reported 1-sigma is at least the formal one and covers this solve's error
    assert np.all(r.sigma_t_mm >= r.formal_sigma_t_mm)
    assert np.all(r.sigma_r_deg >= r.formal_sigma_r_deg)
    assert dt_mm < 4 * r.sigma_translation_mm and dr_deg < 4 * r.sigma_rotation_deg
    doc = r.to_json()
    assert doc["sigma"]["leave_out"]["groups"] == r.n_pairs
    assert len(doc["sigma"]["translation_mm"]) == 3 and doc["warnings"] == []


def _opencv_without_rational(rp: RenderedPairs) -> np.ndarray:
    """What ``calibrate stereo`` gave before: cv2.stereoCalibrate without CALIB_RATIONAL_MODEL
    (k4-k6 of a rational camera dropped)."""
    obj, ia, ib = [], [], []
    for a, b in rp.pairs:
        ids, i1, i2 = np.intersect1d(a.ids, b.ids, return_indices=True)
        obj.append(rp.spec.corners_board()[ids].astype(np.float32).reshape(-1, 1, 3))
        ia.append(a.corners_px[i1].astype(np.float32).reshape(-1, 1, 2))
        ib.append(b.corners_px[i2].astype(np.float32).reshape(-1, 1, 2))
    res = cv2.stereoCalibrate(
        obj,
        ia,
        ib,
        rp.left.K,
        rp.left.dist,
        rp.right.K,
        rp.right.dist,
        (rp.left.width, rp.left.height),
        flags=cv2.CALIB_FIX_INTRINSIC,
    )
    return invert(make_T(res[5], np.asarray(res[6]).reshape(3)))


def test_the_old_rational_error_cannot_pass_the_square_check(mixed: RenderedPairs) -> None:
    rp = mixed
    T_old = _opencv_without_rational(rp)
    assert _err_mm_deg(rp.T_left_right, T_old)[0] > 22.0
    chk = square_length_check(rp.left, rp.right, T_old, rp.pairs, rp.spec)
    assert not chk.passed and "does not fit" in chk.diagnosis
    assert chk.ray_rms_px > 10 * chk.corner_noise_px
    # the solve itself gets it right
    r = stereo_calibrate(rp.left, rp.right, rp.pairs, rp.spec)
    assert _err_mm_deg(rp.T_left_right, r.T_left_right)[0] < 0.3 and r.square.passed


def test_a_wrong_baseline_or_square_length_fails_the_check(mixed: RenderedPairs) -> None:
    rp = mixed
    truth = square_length_check(rp.left, rp.right, rp.T_left_right, rp.pairs, rp.spec)
    assert truth.passed and truth.rays_meet
    # the tolerance is the check's own 3 sigma: well under the old fixed 1 %
    assert 0 < truth.tolerance < 0.003 and truth.tolerance == pytest.approx(3 * truth.sigma_ratio)
    # a baseline 0.5 % long (0.3 mm): the rays still meet, the board comes out too big
    long = rp.T_left_right.copy()
    long[:3, 3] *= 1.005
    chk = square_length_check(rp.left, rp.right, long, rp.pairs, rp.spec)
    assert chk.rays_meet and not chk.passed and "baseline is wrong" in chk.diagnosis
    assert chk.ratio == pytest.approx(1.005, abs=1e-3)
    # the true baseline with a board printed 0.5 % large, or entered in millimetres
    big = dataclasses.replace(rp.spec, square_length_m=0.0345 * 1.005, marker_length_m=0.0262)
    chk = square_length_check(rp.left, rp.right, rp.T_left_right, rp.pairs, big)
    assert not chk.passed and "print scale" in chk.diagnosis
    mm = dataclasses.replace(rp.spec, square_length_m=34.5, marker_length_m=26.0)
    chk = square_length_check(rp.left, rp.right, rp.T_left_right, rp.pairs, mm)
    assert not chk.passed and "millimetres" in chk.diagnosis
    # a known 1-sigma of the baseline widens the tolerance by its relative size
    loose = square_length_check(rp.left, rp.right, long, rp.pairs, rp.spec, sigma_baseline_m=0.2e-3)
    assert loose.tolerance > 3 * 0.2e-3 / 0.0603 and loose.passed


@pytest.mark.slow
def test_reported_sigma_matches_the_spread_over_seeds() -> None:
    """RMS error over 10 rendered rigs (12 pairs each) against the RMS reported 1-sigma (x1.5
    either way)."""
    errs, sigs = [], []
    for seed in range(10):
        rp = render_pairs("pinhole", "rational", 100 + seed)
        r = stereo_calibrate(rp.left, rp.right, rp.pairs, rp.spec)
        errs.append(_err_mm_deg(rp.T_left_right, r.T_left_right))
        sigs.append((r.sigma_translation_mm, r.sigma_rotation_deg))
    e = np.sqrt(np.mean(np.square(errs), axis=0))
    s = np.sqrt(np.mean(np.square(sigs), axis=0))
    ratio = e / s
    assert np.all(ratio > 1 / 1.5) and np.all(ratio < 1.5), ratio


def _delete_d_sigma(st: StereoSet, full: np.ndarray, d: int, step: int = 1) -> tuple[float, float]:
    """Delete-d jackknife 1-sigma (translation norm mm, rotation norm deg) over every
    ``step``-th subset of pairs left out."""
    n = len(st.pairs)
    deltas = []
    for out in list(itertools.combinations(range(n), d))[::step]:
        keep = [st.pairs[i] for i in range(n) if i not in out]
        sub = stereo_calibrate(st.left, st.right, keep, st.spec, leave_out=False)
        deltas.append(pose_delta(full, sub.T_left_right))
    a = np.array(deltas) - np.mean(deltas, axis=0)
    var = np.diag((n - d) / (d * len(deltas)) * (a.T @ a))
    return float(np.sqrt(var[:3].sum())) * 1000, float(np.degrees(np.sqrt(var[3:].sum())))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["opencv_chessboard_stereo", "ros_fisheye_stereo"])
def test_real_pairs_report_their_leave_out_spread(name: str) -> None:
    st = SETS[name]()
    if st is None:
        pytest.skip(f"real data set {name} absent (../shared/data/real or tests/data/real)")
    r = stereo_calibrate(st.left, st.right, st.pairs, st.spec)
    # real pairs spread more than the corner noise explains: that spread is what is reported
    assert r.sigma_translation_mm > 1.5 * float(np.linalg.norm(r.formal_sigma_t_mm))
    assert any("spread over pairs" in w for w in r.warnings)
    assert r.square.passed, r.square.diagnosis
    # against the delete-2 jackknife (the solver leaves one out); every subset (78) of the
    # chessboard pairs, every other (33 of 66) of the slower fisheye pairs
    s_t, s_r = _delete_d_sigma(st, r.T_left_right, 2, 1 if name.startswith("opencv") else 2)
    assert 0.5 < r.sigma_translation_mm / s_t < 2.0, (r.sigma_translation_mm, s_t)
    assert 0.5 < r.sigma_rotation_deg / s_r < 2.0, (r.sigma_rotation_deg, s_r)
    if name == "opencv_chessboard_stereo":
        # its README (stereoCalibrate, CALIB_FIX_INTRINSIC): rms 0.217 px, T 3.328 squares
        assert abs(r.rms_px - 0.217) < 0.01
        assert abs(r.baseline_m / st.spec.square_length_m - 3.328) < 0.01
    else:
        # the published rotation (R2^T R1 of its rectification, 46 pairs) within 2 sigma
        exp = json.loads((DATA / name / "expected.json").read_text())
        R_rl = np.array(exp["R2_right"]).T @ np.array(exp["R1_left"])
        d_rot = np.degrees(rotation_angle_rad(invert(r.T_left_right)[:3, :3], R_rl))
        assert d_rot < 2 * r.sigma_rotation_deg, (d_rot, r.sigma_rotation_deg)


def test_few_pairs_say_the_sigma_is_formal_only(mixed: RenderedPairs) -> None:
    rp = mixed
    r = stereo_calibrate(rp.left, rp.right, rp.pairs[:3], rp.spec)
    assert r.leave_out_groups == 0 and np.all(r.sigma_t_mm == r.formal_sigma_t_mm)
    assert any("formal one" in w for w in r.warnings)
    assert r.to_json()["sigma"]["leave_out"]["translation_mm"] == [None, None, None]


def test_the_intrinsics_covariance_is_propagated(mixed: RenderedPairs) -> None:
    """Intrinsics drawn from a covariance: the spread of the solutions over 16 draws against
    the propagated 1-sigma (x1.5 either way); without a covariance that share is zero."""
    rp = mixed
    C = np.diag([1.0] * 4 + [0.0] * 8)  # fx, fy, cx, cy: 1 px (1-sigma), distortion exact
    C_l, C_r = C[:9, :9], C  # pinhole (9 parameters), rational (12)
    ref = stereo_calibrate(rp.left, rp.right, rp.pairs, rp.spec, intrinsics_cov=(C_l, C_r))
    assert np.all(ref.intrinsics_sigma_t_mm > 0) and ref.sigma_translation_mm > float(
        np.linalg.norm(ref.formal_sigma_t_mm)
    )
    rng = np.random.default_rng(5)
    deltas = []
    for _ in range(16):
        cams = []
        for cam, c in ((rp.left, C_l), (rp.right, C_r)):
            d = rng.multivariate_normal(np.zeros(len(c)), c)
            K = cam.K.copy()
            K[0, 0] += d[0]
            K[1, 1] += d[1]
            K[0, 2] += d[2]
            K[1, 2] += d[3]
            cams.append(dataclasses.replace(cam, K=K))
        r = stereo_calibrate(cams[0], cams[1], rp.pairs, rp.spec, leave_out=False)
        deltas.append(pose_delta(ref.T_left_right, r.T_left_right))
    a = np.array(deltas)
    spread_t = float(np.sqrt(np.mean(np.sum(a[:, :3] ** 2, axis=1)))) * 1000
    spread_r = float(np.degrees(np.sqrt(np.mean(np.sum(a[:, 3:] ** 2, axis=1)))))
    pred_t = float(np.linalg.norm(ref.intrinsics_sigma_t_mm))
    pred_r = float(np.linalg.norm(ref.intrinsics_sigma_r_deg))
    assert 1 / 1.5 < spread_t / pred_t < 1.5, (spread_t, pred_t)
    assert 1 / 1.5 < spread_r / pred_r < 1.5, (spread_r, pred_r)
    with pytest.raises(BadInput, match="parameters"):
        stereo_calibrate(rp.left, rp.right, rp.pairs, rp.spec, intrinsics_cov=(C, None))


def test_bouguet_pairs_agree_with_the_published_result_within_the_sigmas() -> None:
    """The same 13 pairs with Bouguet's 30 mm squares: the difference to his published solve
    (14 pairs, intrinsics re-estimated; his +- is about 3 sigma) within 2 combined sigmas."""
    from service.geometry import T_from_rvec_tvec

    st = SETS["bouguet_stereo_example5"]()
    assert st is not None
    exp = json.loads((DATA / "bouguet_stereo_example5" / "expected.json").read_text())
    r = stereo_calibrate(st.left, st.right, st.pairs, st.spec)
    T_pub = invert(T_from_rvec_tvec(np.array(exp["om_rad"]), np.array(exp["T_mm"]) / 1000))
    pub_t_mm = np.array(exp["T_pm_mm"]) / 3  # his 1-sigma, in the right camera's frame
    pub_r_deg = np.degrees(np.array(exp["om_pm_rad"]) / 3)
    d_base = abs(r.baseline_m * 1000 - exp["baseline_mm"])
    assert d_base < 2 * np.hypot(r.sigma_baseline_mm, pub_t_mm[0])
    d_rot = np.degrees(rotation_angle_rad(r.T_left_right[:3, :3], T_pub[:3, :3]))
    assert d_rot < 2 * np.hypot(r.sigma_rotation_deg, np.linalg.norm(pub_r_deg))
    assert r.square.passed and r.leave_out_groups == 13
