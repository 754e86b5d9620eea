"""The rig solve (wrist + fixed camera) and validation: true rig passes, a 3 mm error fails."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from calib_sim import SPEC, render_setup

from service.calibration.model import CameraCalibration
from service.calibration.rig import RigCamera, RigSolution, RigView, solve_rig
from service.calibration.validation import ValidationThresholds, validate_rig
from service.errors import BadInput
from service.geometry import rotation_angle_rad
from service.sim import Scene, SimCamera, look_at, render_frame
from service.vision.charuco import CharucoDetection, detect_charuco

N_SOLVE, N_HOLD = 10, 4


@pytest.fixture(scope="module")
def rig() -> dict[str, object]:
    v = render_setup("eye-in-hand", 21, n_poses=N_SOLVE + N_HOLD)
    centre = (v.Z_true @ np.append(SPEC.corners_board().mean(axis=0), 1.0))[:3]
    out_of_print = -v.Z_true[:3, 2]  # the board's z points into the print
    eye = centre + 0.45 * out_of_print + 0.08 * v.Z_true[:3, 0]
    T_base_fixed = look_at(eye, centre, up=v.Z_true[:3, 1])
    fixed = SimCamera(
        camera_id="fixed", model=v.camera, parent="base", T_parent_camera=T_base_fixed
    )
    scene = Scene(cameras=(v.scene.cameras[0], fixed), board=v.scene.board, table_z_m=None)
    rng = np.random.default_rng(5)

    def noisy(d: CharucoDetection) -> CharucoDetection:
        c = d.corners_px + rng.normal(size=d.corners_px.shape) * 0.2
        return CharucoDetection(
            ids=d.ids, corners_px=c, n_markers=d.n_markers, image_size=d.image_size
        )

    views = []
    for i, T in enumerate(v.T_base_ee):
        views.append(
            RigView(camera_id="cam", pose=i, detection=noisy(detect_charuco(v.images[i], SPEC)))
        )
        img = render_frame(scene, "fixed", T, 0.0, np.random.default_rng([9, i]))
        views.append(RigView(camera_id="fixed", pose=i, detection=noisy(detect_charuco(img, SPEC))))
    return {"v": v, "views": views, "T_base_fixed": T_base_fixed}


def _cams(v: object) -> list[RigCamera]:
    cam = v.camera  # type: ignore[attr-defined]
    return [
        RigCamera(camera_id="cam", intrinsics=cam, parent="ee"),
        RigCamera(camera_id="fixed", intrinsics=cam, parent="base"),
    ]


def test_rig_solve_and_validation(rig: dict[str, object]) -> None:
    v = rig["v"]
    views: list[RigView] = rig["views"]  # type: ignore[assignment]
    solve = [x for x in views if x.pose < N_SOLVE]
    held = [x for x in views if x.pose >= N_SOLVE]
    sol = solve_rig(_cams(v), v.T_base_ee, solve, SPEC, robot_sigma_mm=None, robot_sigma_deg=None)  # type: ignore[attr-defined]
    for cid, T_true in (("cam", v.X_true), ("fixed", rig["T_base_fixed"])):  # type: ignore[attr-defined]
        T = sol.cameras[cid].T_parent_camera
        # Within 3 of the solve's own 1-sigma lengths (the fixed camera, seeing the board only
        # from 0.45 m over 10 poses, is the weaker: ~0.7 mm / 0.09 deg), and under 1 mm, 0.15 deg.
        st = float(np.linalg.norm(sol.sigma_t_mm[cid]))
        sr = float(np.linalg.norm(sol.sigma_r_deg[cid]))
        e_t = float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])) * 1000  # type: ignore[index]
        e_r = float(np.degrees(rotation_angle_rad(T[:3, :3], T_true[:3, :3])))  # type: ignore[index]
        assert e_t < min(3 * st, 1.0) and e_r < min(3 * sr, 0.15), (cid, e_t, st, e_r, sr)
        assert np.all(sol.sigma_t_mm[cid] < 1.0)
    report = validate_rig(sol, v.T_base_ee, held, SPEC)  # type: ignore[attr-defined]
    assert report.passed, report.to_json()
    names = {c.name for c in report.checks}
    assert names == {
        "heldout_reprojection_rms",
        "heldout_reprojection_mm",
        "consistency_translation",
        "consistency_rotation",
        "robot_projection_mean",
        "robot_projection_max",
    }
    # The same rig with the fixed camera's pose 3 mm off the truth fails (offset from the true
    # pose, not from the solve's, whose own ~1 mm error could cancel part of it).
    bad_T = np.array(rig["T_base_fixed"], dtype=np.float64)
    bad_T[:3, 3] += np.array([0.003, 0.0, 0.0])
    bad = dataclasses.replace(
        sol,
        cameras={
            **sol.cameras,
            "fixed": dataclasses.replace(sol.cameras["fixed"], T_parent_camera=bad_T),
        },
    )
    bad_report = validate_rig(bad, v.T_base_ee, held, SPEC)  # type: ignore[attr-defined]
    assert not bad_report.passed
    # The held-out reprojection catches it (~2 px against 1 px); the cross-camera consistency
    # measures the offset (3 mm at its 3 mm threshold is a coin toss, so only its value is checked).
    assert "heldout_reprojection_rms" in {c.name for c in bad_report.failed()}
    cons = {c.name: c.value for c in bad_report.checks}["consistency_translation"]
    assert 2.5 < cons < 3.5, cons
    # thresholds are configurable
    lax = validate_rig(
        bad,
        v.T_base_ee,
        held,
        SPEC,
        ValidationThresholds(
            consistency_mm=10.0,
            heldout_mm=10.0,  # type: ignore[attr-defined]
            heldout_rms_px=10.0,
        ),
    )
    assert lax.passed


def test_true_rig_passes_validation(rig: dict[str, object]) -> None:
    v = rig["v"]
    views: list[RigView] = rig["views"]  # type: ignore[assignment]
    cams = {
        "cam": CameraCalibration(
            camera_id="cam",
            serial="",
            intrinsics=v.camera,
            parent="ee",  # type: ignore[attr-defined]
            T_parent_camera=v.X_true,
        ),  # type: ignore[attr-defined]
        "fixed": CameraCalibration(
            camera_id="fixed",
            serial="",
            intrinsics=v.camera,
            parent="base",  # type: ignore[attr-defined]
            T_parent_camera=rig["T_base_fixed"],
        ),  # type: ignore[arg-type]
    }
    true = RigSolution(cameras=cams, board_parent="base", T_bparent_board=v.Z_true)  # type: ignore[attr-defined]
    assert validate_rig(true, v.T_base_ee, views, SPEC).passed  # type: ignore[attr-defined]


def test_rig_without_a_hand_eye_camera_is_refused(rig: dict[str, object]) -> None:
    v = rig["v"]
    views = [x for x in rig["views"] if x.camera_id == "fixed"]  # type: ignore[attr-defined]
    with pytest.raises(BadInput, match="moves relative to the board"):
        solve_rig(_cams(v)[1:], v.T_base_ee, views, SPEC)  # type: ignore[attr-defined]
