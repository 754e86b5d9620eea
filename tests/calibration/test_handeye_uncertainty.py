"""Hand-eye 1-sigma that includes unmodelled error: rendered rigs and the real hand-eye sets.

The reported 1-sigma is the model's (corner noise at the residuals' sigma plus the configured
FK accuracy) unless the leave-k-out spread over the poses says the model misses something. On
renders it must match the error over seeds (x1.5) also when the robot is worse than configured;
on real sets, where no truth exists, it must be within x2 of the leave-k-out spread measured by
re-solving without each group of poses.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from calib_sim import SPEC, render_setup
from handeye_real import DATA, LOADERS, MOVEIT_PUBLISHED_T, SHARED, moveit_pose_pairs
from test_handeye import _err

from service.calibration.handeye import HandEyeResult, calibrate_handeye
from service.calibration.handeye_poses import PoseHandEyeResult, calibrate_handeye_poses
from service.errors import BadInput


def _norms(u: Any) -> tuple[float, float]:
    return u.translation_norm_mm, u.rotation_norm_deg


@pytest.mark.parametrize("setup", ["eye-in-hand", "eye-to-hand"])
def test_a_robot_worse_than_configured_is_caught_by_the_leave_k_out_spread(setup: str) -> None:
    """FK really 0.5 mm / 0.05 deg per axis, configured 0.1 / 0.01: the model alone is ~3x too
    confident; the reported 1-sigma still matches the error over seeds within x1.5."""
    errs, total, model = [], [], []
    for seed in range(8):
        v = render_setup(setup, seed + 300, n_poses=15, robot_noise=(0.5, 0.05))
        r = calibrate_handeye(
            v.T_base_ee,
            v.detections(noise_px=0.2, seed=seed),
            v.camera,
            SPEC,
            setup=setup,  # type: ignore[arg-type]
        )
        assert r.uncertainty_X is not None
        errs.append(_err(r.X, v.X_true))
        total.append((r.sigma_translation_mm, r.sigma_rotation_deg))
        model.append(_norms(r.uncertainty_X.model))
    rms = np.sqrt(np.mean(np.square(errs), axis=0))
    ratio_total = rms / np.median(total, axis=0)
    ratio_model = rms / np.median(model, axis=0)
    assert np.all((ratio_total > 1 / 1.5) & (ratio_total < 1.5)), ratio_total
    # The case this exists for: the model alone would claim far too little.
    assert np.all(ratio_model > 1.5), ratio_model


@pytest.fixture(scope="module")
def sim_result() -> tuple[HandEyeResult, HandEyeResult]:
    v = render_setup("eye-in-hand", 21, n_poses=12, robot_noise=(0.1, 0.01))
    dets = v.detections(noise_px=0.2, seed=21)
    full = calibrate_handeye(v.T_base_ee, dets, v.camera, SPEC)
    none = calibrate_handeye(
        v.T_base_ee, dets, v.camera, SPEC, leave_out=0, robot_sigma_mm=None, robot_sigma_deg=None
    )
    return full, none


def test_components_add_up_and_are_in_the_json(
    sim_result: tuple[HandEyeResult, HandEyeResult],
) -> None:
    full, none = sim_result
    u = full.uncertainty_X
    assert u is not None and u.leave_k_out is not None and full.leave_k_out is not None
    assert full.leave_k_out.k == 1 and full.leave_k_out.groups == 12
    for a, b, c in (
        (u.model.translation_mm, u.formal.translation_mm, u.fk.translation_mm),
        (u.model.rotation_deg, u.formal.rotation_deg, u.fk.rotation_deg),
    ):
        np.testing.assert_allclose(a**2, b**2 + c**2, rtol=1e-9)
    assert np.all(u.fk.translation_mm > 0)
    # Each axis of the total is the model's or, where flagged, the leave-k-out spread.
    tot = np.concatenate([u.total.translation_mm, u.total.rotation_deg])
    mod = np.concatenate([u.model.translation_mm, u.model.rotation_deg])
    lko = np.concatenate([u.leave_k_out.translation_mm, u.leave_k_out.rotation_deg])
    flag = np.array(u.data_exceed_model)
    np.testing.assert_allclose(tot, np.where(flag, lko, mod))
    np.testing.assert_allclose(full.sigma_X_t_mm, u.total.translation_mm)
    doc = json.loads(json.dumps(full.to_json()))
    comp = doc["uncertainty_components"]
    assert set(comp["T_ee_camera"]) >= {"formal", "fk", "leave_k_out", "unmodelled", "total"}
    assert comp["fk_accuracy"] == {"translation_mm": 0.1, "rotation_deg": 0.01}
    assert comp["leave_k_out"] == {"k": 1, "groups": 12, "groups_solved": 12}
    assert (
        doc["uncertainty"]["T_ee_camera"]["translation_mm"]
        == comp["T_ee_camera"]["total"]["translation_mm"]
    )
    # Exact robot poses and no jackknife: no FK part, and the total is the formal one.
    un = none.uncertainty_X
    assert un is not None and un.leave_k_out is None and none.leave_k_out is None
    assert np.all(un.fk.translation_mm == 0)
    np.testing.assert_allclose(un.total.translation_mm, un.formal.translation_mm)


def test_bad_uncertainty_settings_are_refused() -> None:
    v = render_setup("eye-in-hand", 12, n_poses=4)
    d = v.detections()
    with pytest.raises(BadInput, match="leave_out"):
        calibrate_handeye(v.T_base_ee, d, v.camera, SPEC, leave_out=-1)
    with pytest.raises(BadInput, match="both robot_sigma_mm and robot_sigma_deg"):
        calibrate_handeye(v.T_base_ee, d, v.camera, SPEC, robot_sigma_deg=None)
    with pytest.raises(BadInput, match="robot_sigma_mm must be a positive"):
        calibrate_handeye(v.T_base_ee, d, v.camera, SPEC, robot_sigma_mm=-0.1)


@pytest.fixture(scope="module", params=LOADERS)
def real_set(request: pytest.FixtureRequest) -> tuple[str, HandEyeResult, HandEyeResult]:
    name = request.param
    folder, load = LOADERS[name]
    if not folder.is_dir():
        pytest.skip(f"real set {name} ({folder}) is not on this machine")
    s = load()
    args = (s.T_base_ee, s.detections, s.camera, s.spec)
    one = calibrate_handeye(*args, setup=s.setup)  # type: ignore[arg-type]
    exact = calibrate_handeye(*args, setup=s.setup, resolve_leave_out=True)  # type: ignore[arg-type]
    return name, one, exact


def test_real_1_sigma_is_within_x2_of_the_leave_k_out_spread(
    real_set: tuple[str, HandEyeResult, HandEyeResult],
) -> None:
    """Real sets with distortion-free published intrinsics (2.5-4.8 px rms): the formal figure
    is 4-6x below what re-solving without each view shows; the reported one is not."""
    name, one, exact = real_set
    assert exact.leave_k_out is not None and exact.leave_k_out.k == 1
    assert exact.leave_k_out.groups_solved == exact.leave_k_out.groups
    for u_one, u_exact in (
        (one.uncertainty_X, exact.uncertainty_X),
        (one.uncertainty_Z, exact.uncertainty_Z),
    ):
        assert u_one is not None and u_exact is not None and u_exact.leave_k_out is not None
        spread = np.array(_norms(u_exact.leave_k_out))
        ratio = np.array(_norms(u_one.total)) / spread
        assert np.all((ratio > 0.5) & (ratio < 2.0)), (name, ratio)
        # The one-step jackknife tracks the re-solves (measured 0.80-0.90 on these sets).
        assert u_one.leave_k_out is not None
        step = np.array(_norms(u_one.leave_k_out)) / spread
        assert np.all((step > 0.7) & (step < 1.3)), (name, step)
    # The model alone (corner noise + configured FK) is what the issue measured: far too
    # confident, and the result says so.
    assert one.uncertainty_X is not None and exact.uncertainty_X is not None
    assert exact.uncertainty_X.leave_k_out is not None
    model = np.array(_norms(one.uncertainty_X.model))
    assert np.all(model < 0.5 * np.array(_norms(exact.uncertainty_X.leave_k_out))), (name, model)
    assert any(one.uncertainty_X.data_exceed_model)
    # ... and a warning the CLI prints under its verdict says so.
    assert any(w.startswith(f"{one.x_name}: the leave-out spread") for w in one.warnings)
    assert one.to_json()["warnings"] == one.warnings


def test_every_real_hand_eye_set_is_covered() -> None:
    """A hand-eye set added under tests/data/real (or the shared sets) must get a loader in
    handeye_real, so the x2 check above runs on it too."""
    known = set(LOADERS) | {"moveit_calibration_handeye"}
    found = []
    for root in (DATA, SHARED):
        if not root.is_dir():
            continue
        for d in sorted(p for p in root.iterdir() if p.is_dir()):
            readme = d / "README.md"
            text = readme.read_text(errors="replace").lower() if readme.is_file() else ""
            if any(w in text for w in ("eye-to-hand", "eye-in-hand", "eye_to_hand", "hand-eye")):
                found.append(d.name)
    assert found, "no real hand-eye set found"
    assert set(found) <= known, sorted(set(found) - known)


@pytest.fixture(scope="module")
def moveit() -> PoseHandEyeResult:
    pairs = moveit_pose_pairs()
    if pairs is None:
        pytest.skip(f"the shared MoveIt pose samples ({SHARED}) are not on this machine")
    return calibrate_handeye_poses(*pairs, setup="eye-to-hand")


def test_moveit_pose_pairs_give_the_published_pose_and_an_honest_1_sigma(
    moveit: PoseHandEyeResult,
) -> None:
    r = moveit
    exp = MOVEIT_PUBLISHED_T
    t = r.X[:3, 3]
    # handeye_solver_test.cpp: isApprox(0.01) on the camera pose in the base frame
    assert np.linalg.norm(t - exp) <= 0.01 * min(np.linalg.norm(t), np.linalg.norm(exp))
    assert r.leave_k_out is not None and r.leave_k_out.k == 3 and r.leave_k_out.groups == 16
    for u in (r.uncertainty_X, r.uncertainty_Z):
        assert u.leave_k_out is not None
        ratio = np.array(_norms(u.total)) / np.array(_norms(u.leave_k_out))
        assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # The sample noise the residuals imply (a few mm in the camera frame) is what the formal
    # figure rests on; the 1 mm-rounded published pose is within 2 sigma per axis (+ rounding).
    assert 1.0 < r.sigma_sample_mm < 10.0
    sig = r.uncertainty_X.total.translation_mm / 1000
    assert np.all(np.abs(t - exp) <= 2 * sig + 0.0005), (t - exp, sig)
    doc = r.to_json()
    assert doc["uncertainty_components"]["T_base_camera"]["leave_k_out"] is not None


def test_pose_pairs_recover_a_rendered_rig() -> None:
    """Board poses by PnP of rendered views: the pose-pair solve finds X within its 1-sigma."""
    from service.vision.charuco import board_pose

    errs, sig = [], []
    for seed in range(4):
        v = render_setup("eye-to-hand", 2000 + seed, n_poses=15)
        dets = v.detections(noise_px=0.2, seed=seed)
        C = [board_pose(d, SPEC, v.camera).T_camera_board for d in dets]
        r = calibrate_handeye_poses(
            v.T_base_ee, C, setup="eye-to-hand", robot_sigma_mm=None, robot_sigma_deg=None
        )
        errs.append(_err(r.X, v.X_true)[0])
        sig.append(r.uncertainty_X.total.translation_norm_mm)
    assert np.median(errs) < 1.0
    assert 1 / 2 < np.sqrt(np.mean(np.square(errs))) / np.median(sig) < 2, (errs, sig)


def test_pose_pairs_refuse_bad_input() -> None:
    v = render_setup("eye-to-hand", 2001, n_poses=4)
    C = [np.eye(4)] * 4
    with pytest.raises(BadInput, match="4 robot poses but 3 board poses"):
        calibrate_handeye_poses(v.T_base_ee, C[:3])
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(BadInput, match="board pose 1 is not a rigid transform"):
        calibrate_handeye_poses(v.T_base_ee, [np.eye(4), bad, np.eye(4), np.eye(4)])
    with pytest.raises(BadInput, match="setup must be"):
        calibrate_handeye_poses(v.T_base_ee, C, setup="robot-world")
