"""Calwatch against published results on the real sets of tests/data/real (see real_sets.py)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from real_sets import (
    bouguet_stereo_figures,
    ros_fisheye_figures,
    ros_fisheye_stereo_figures,
    visp_eye_in_hand_figures,
    visp_eye_to_hand_figures,
)


@pytest.fixture(scope="module")
def visp() -> dict[str, Any]:
    return visp_eye_in_hand_figures()


@pytest.fixture(scope="module")
def visp_eth() -> dict[str, Any]:
    return visp_eye_to_hand_figures()


@pytest.fixture(scope="module")
def fisheye() -> dict[str, Any]:
    return ros_fisheye_figures()


@pytest.fixture(scope="module")
def fisheye_pair() -> dict[str, Any]:
    return ros_fisheye_stereo_figures()


@pytest.fixture(scope="module")
def bouguet() -> dict[str, Any]:
    return bouguet_stereo_figures()


def test_visp_closed_form_reproduces_the_published_eye_in_hand(visp: dict[str, Any]) -> None:
    assert visp["n_views"] == 8
    # ViSP's solver and Park's closed form minimise the same rotation/translation residuals of
    # AX = XB over the same 8 PnP poses; the only difference is the corners' sub-pixel
    # refinement (ViSP's own detection vs ours), measured at 0.02 mm / 0.014 deg. 0.5 mm /
    # 0.1 deg leaves room for another sub-pixel refiner and stays a tenth of the 5.4 mm /
    # 0.46 deg that ViSP reports as the residual of its own estimate.
    for name, (dt, dr) in (
        ("calwatch park", visp["calwatch_initial_err_mm_deg"]["park"]),
        ("opencv park", visp["opencv_err_mm_deg"]["park"]),
    ):
        assert dt < 0.5 and dr < 0.1, (name, dt, dr)


def test_visp_refined_eye_in_hand_is_honest_about_its_distance_from_the_published(
    visp: dict[str, Any],
) -> None:
    # The factory intrinsics have no distortion, so the refinement (reprojection error) bends
    # the hand-eye to absorb the lens; ViSP says its own estimate is good to 5.4 mm / 0.46 deg.
    # What must hold: the published result lies within 2 of Calwatch's reported 1-sigma (the
    # uncertainty is honest), and the translation within twice ViSP's own residual.
    dt, dr = visp["calwatch_err_mm_deg"]
    assert dt < 2 * visp["calwatch_sigma_mm"], (dt, visp["calwatch_sigma_mm"])
    assert dr < 2 * visp["calwatch_sigma_deg"], (dr, visp["calwatch_sigma_deg"])
    assert dt < 2 * visp["visp_residual_mm_deg"][0]
    assert visp["calwatch_rms_px"] < 6.0  # closed forms give 5.8-6.2 px; refining may not worsen


def test_visp_eye_to_hand_from_one_tag_is_near_the_published(visp_eth: dict[str, Any]) -> None:
    assert visp_eth["n_views"] == 8
    # One 48 mm tag at 0.5-1 m is 60-90 px wide: each pose's PnP is good to millimetres, and
    # ViSP reports its own estimate's residual as 2.35 mm / 0.51 deg. The closed forms of
    # Calwatch and OpenCV differ in the PnP they start from (Calwatch's board pose on the four
    # corners, OpenCV's IPPE_SQUARE), measured at 0.4-2.5 mm and 6.4-8.0 mm from ViSP's.
    # Bounds: the published pose within 2 of Calwatch's reported 1-sigma and within twice
    # ViSP's residual plus that 1-sigma; rotation within 2 deg (4 x ViSP's residual).
    dt, dr = visp_eth["calwatch_err_mm_deg"]
    assert dt < 2 * visp_eth["calwatch_sigma_mm"], (dt, visp_eth["calwatch_sigma_mm"])
    assert dr < 2 * visp_eth["calwatch_sigma_deg"], (dr, visp_eth["calwatch_sigma_deg"])
    assert dt < 2 * visp_eth["visp_residual_mm_deg"][0] + visp_eth["calwatch_sigma_mm"]
    assert dr < 4 * visp_eth["visp_residual_mm_deg"][1]
    for m in ("tsai", "park"):
        cdt, cdr = visp_eth["opencv_err_mm_deg"][m]
        assert cdt < 15.0 and cdr < 2.0, (m, cdt, cdr)


def test_bouguet_stereo_matches_the_published_pair(bouguet: dict[str, Any]) -> None:
    assert bouguet["n_pairs"] == 13
    # Bouguet's +- is about 3 sigma of his 14-pair solve; ours differs only in the missing pair
    # 10, automatic corners and fixed per-camera intrinsics, so each component must fall inside
    # that interval (for Calwatch and for plain OpenCV alike), the baseline within T_x's.
    pT, pmT = np.array(bouguet["published_T_mm"]), np.array(bouguet["published_T_pm_mm"])
    po, pmo = np.array(bouguet["published_om_rad"]), np.array(bouguet["published_om_pm_rad"])
    for who in ("calwatch", "opencv"):
        dT = np.abs(np.array(bouguet[f"{who}_T_mm"]) - pT)
        do = np.abs(np.array(bouguet[f"{who}_om_rad"]) - po)
        assert np.all(dT <= pmT), (who, dT)
        assert np.all(do <= pmo), (who, do)
        db = abs(bouguet[f"{who}_baseline_mm"] - bouguet["published_baseline_mm"])
        assert db <= pmT[0], (who, db)
    # the 30 mm square, triangulated through the calibrated pair, agrees with the print
    assert bouguet["calwatch_square_passed"]
    assert abs(bouguet["calwatch_square_ratio"] - 1) < 0.005
    assert bouguet["calwatch_rms_px"] < 0.3


def test_ros_fisheye_reproduces_the_published_intrinsics(fisheye: dict[str, Any]) -> None:
    assert fisheye["n_views"] == 24
    pub = np.array(fisheye["published"])
    # Calwatch's fisheye solve with upstream's options (every corner, flat board) and plain
    # cv2.fisheye both redo upstream's computation on our corners: what is left is the OpenCV
    # version (2018's 3.x against 5.x) in findChessboardCorners/cornerSubPix, measured at
    # <= 0.08 % in focal length and <= 0.31 px in the principal point. Bounds: 0.2 % and 0.5 px.
    for who in ("calwatch_plain", "opencv"):
        v = np.array(fisheye[who])
        assert np.all(np.abs(v[:2] / pub[:2] - 1) < 0.002), (who, v)
        assert np.all(np.abs(v[2:] - pub[2:]) < 0.5), (who, v)
    # Calwatch's defaults (with the per-corner rejection of the newer solver) leave out the
    # corners beyond 4 robust sigmas (here 16 %, mostly the blurred rim) and fit the board's
    # warp: fx moves about 1 % below the published value, 3 of its own 1-sigma. Bound: 1.5 %
    # and 3 px; the rms it reports (over the corners it kept) is no worse than OpenCV's.
    v = np.array(fisheye["calwatch"])
    assert np.all(np.abs(v[:2] / pub[:2] - 1) < 0.015), v
    assert np.all(np.abs(v[2:] - pub[2:]) < 3.0), v
    assert fisheye["calwatch_rms_px"] <= fisheye["opencv_rms_px"] + 1e-3


def test_ros_fisheye_pair_rotation_and_baseline_direction_match_the_published(
    fisheye_pair: dict[str, Any],
) -> None:
    assert fisheye_pair["n_pairs"] == 12
    # Published: the ROS tool's own joint fisheye solve over all 46 pairs (its intrinsics differ
    # from ours by ~1.5 px in focal length); here 12 pairs with intrinsics fixed per camera, so
    # the difference is mostly the intrinsics', which the pair's 1-sigma (leave-out over pairs,
    # intrinsics fixed) does not claim to cover. Measured: Calwatch 1.05 deg / 1.30 deg with the
    # plain intrinsics solve, 0.48 / 0.73 with per-corner rejection; OpenCV's
    # fisheye.stereoCalibrate 1.13 / 1.49. Bounds: rotation 1.5 deg, direction 2 deg, for both.
    for who in ("calwatch", "opencv"):
        r, t = fisheye_pair[f"{who}_rot_err_deg"], fisheye_pair[f"{who}_dir_err_deg"]
        assert r < 1.5 and t < 2.0, (who, r, t)
    # both solvers agree on the baseline's length in squares (its unit is not published)
    b_cw, b_cv = fisheye_pair["calwatch_baseline_squares"], fisheye_pair["opencv_baseline_squares"]
    assert abs(b_cw / b_cv - 1) < 0.01
