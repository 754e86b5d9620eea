"""Hand-eye: rendered rigs over seeds, the MoveIt and ROS-Industrial real sets, degenerate input."""

from __future__ import annotations

import numpy as np
import pytest
from calib_sim import SPEC, render_setup
from handeye_real import MOVEIT_PUBLISHED_T, SHARED, industrial, moveit_pose_pairs

from service.calibration.handeye import (
    HAND_EYE_METHODS,
    DegenerateHandEye,
    calibrate_handeye,
    closed_form,
)
from service.errors import BadInput
from service.geometry import invert, rotation_angle_rad
from service.vision.charuco import board_pose

SEEDS = range(8)  # the bench runs all 50


def _err(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    return (
        float(np.linalg.norm(A[:3, 3] - B[:3, 3]) * 1000),
        float(np.degrees(rotation_angle_rad(A[:3, :3], B[:3, :3]))),
    )


@pytest.mark.parametrize("setup", ["eye-in-hand", "eye-to-hand"])
def test_refinement_beats_closed_form_and_knows_its_uncertainty(setup: str) -> None:
    refined, best_cf, sig_t, sig_r = [], [], [], []
    for seed in SEEDS:
        # Distinct rigs per setup: on the same seeds eye-to-hand is eye-in-hand with frames swapped.
        v = render_setup(setup, seed + (2000 if setup == "eye-to-hand" else 0), n_poses=15)
        # Realistic corner noise: 0.2 px per axis on the rendered detections (anchors 2.6 "B").
        dets = v.detections(noise_px=0.2, seed=seed)
        r = calibrate_handeye(
            v.T_base_ee,
            dets,
            v.camera,
            SPEC,
            setup=setup,  # type: ignore[arg-type]
            robot_sigma_mm=None,
            robot_sigma_deg=None,
        )
        refined.append(_err(r.X, v.X_true))
        best_cf.append({s.method: _err(s.X, v.X_true) for s in r.initial})
        sig_t.append(r.sigma_translation_mm)
        sig_r.append(r.sigma_rotation_deg)
    ref = np.array(refined)
    med_t, med_r = np.median(ref, axis=0)
    assert med_t <= 0.5 and med_r <= 0.05, (med_t, med_r)
    cf_t = min(np.median([b[m][0] for b in best_cf]) for m in best_cf[0])
    cf_r = min(np.median([b[m][1] for b in best_cf]) for m in best_cf[0])
    assert med_t <= 0.5 * cf_t, (med_t, cf_t)
    assert med_r <= 0.5 * cf_r, (med_r, cf_r)
    # 1-sigma vs the spread over seeds: the RMS error length against the predicted one.
    rms_t, rms_r = np.sqrt(np.mean(ref**2, axis=0))
    assert 1 / 1.5 < rms_t / np.median(sig_t) < 1.5, (rms_t, np.median(sig_t))
    assert 1 / 1.5 < rms_r / np.median(sig_r) < 1.5, (rms_r, np.median(sig_r))


def test_robot_pose_noise_is_modelled() -> None:
    """0.1 mm / 0.01 deg robot noise: the errors-in-variables model keeps its 1-sigma honest."""
    errs, sig = [], []
    for seed in range(6):
        v = render_setup("eye-in-hand", seed, n_poses=15, robot_noise=(0.1, 0.01))
        r = calibrate_handeye(v.T_base_ee, v.detections(), v.camera, SPEC)
        errs.append(_err(r.X, v.X_true)[0])
        sig.append(r.sigma_translation_mm)
    assert np.median(errs) < 0.6
    assert 1 / 1.5 < np.sqrt(np.mean(np.square(errs))) / np.median(sig) < 1.5


def test_moveit_pose_samples_give_the_published_camera_pose() -> None:
    pairs = moveit_pose_pairs()
    if pairs is None:
        pytest.skip(f"the shared MoveIt pose samples ({SHARED}) are not on this machine")
    T_base_ee, T_cam_board = pairs
    exp = MOVEIT_PUBLISHED_T
    for m in ("tsai", "park", "daniilidis"):
        X, _ = closed_form(m, T_base_ee, T_cam_board)  # eye-to-hand: M_i = T_base_ee
        t = X[:3, 3]
        # the test's isApprox(0.01): |a - b| <= 0.01 min(|a|, |b|)
        assert np.linalg.norm(t - exp) <= 0.01 * min(np.linalg.norm(t), np.linalg.norm(exp)), (m, t)


@pytest.mark.skipif(
    not (SHARED / "industrial_calibration_charuco_handeye").is_dir(),
    reason=f"the shared real data sets ({SHARED}) are not on this machine",
)
def test_industrial_eye_to_hand_meets_upstream_acceptance() -> None:
    s = industrial()
    Ts, dets, cam, spec = s.T_base_ee, s.detections, s.camera, s.spec
    assert len(dets) == 14  # images with 4 and 9 of 24 corners are dropped
    r = calibrate_handeye(Ts, dets, cam, spec, setup="eye-to-hand")
    # upstream: sqrt(final_cost / residuals) = half the 2-D rms, below 1.5 px
    assert r.rms_px / 2 < 1.5
    pos, ori = [], []
    for T, det in zip(Ts, dets, strict=True):
        pred = invert(r.X) @ T @ r.Z
        pnp = board_pose(det, spec, cam).T_camera_board
        pos.append(np.linalg.norm(pred[:3, 3] - pnp[:3, 3]))
        ori.append(rotation_angle_rad(pred[:3, :3], pnp[:3, :3]))
    assert np.mean(pos) < 0.006 and np.mean(ori) < 0.02617993877991494
    # and near the upstream guess (README: ~10 mm and 0.2 deg from it)
    assert s.published_X is not None  # upstream's guess
    t_mm, r_deg = _err(r.X, s.published_X)
    assert t_mm < 20 and r_deg < 1.0


def test_too_few_poses_and_parallel_rotations_are_refused() -> None:
    v = render_setup("eye-in-hand", 11, n_poses=6, max_tilt_deg=0.0)
    dets = v.detections()
    with pytest.raises(DegenerateHandEye, match="at least 3"):
        calibrate_handeye(v.T_base_ee[:2], dets[:2], v.camera, SPEC)
    # No tilt: every view only rolls about the camera axis, so all robot rotations are parallel.
    with pytest.raises(DegenerateHandEye, match="parallel"):
        calibrate_handeye(v.T_base_ee, dets, v.camera, SPEC)
    with pytest.raises(BadInput, match="unknown hand-eye method"):
        ok = render_setup("eye-in-hand", 12, n_poses=4)
        calibrate_handeye(ok.T_base_ee, ok.detections(), ok.camera, SPEC, method="magic")
    assert set(HAND_EYE_METHODS) == {"tsai", "park", "horaud", "andreff", "daniilidis"}
