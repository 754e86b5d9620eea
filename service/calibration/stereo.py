"""Stereo extrinsics with fixed intrinsics, their honest uncertainty, and the square-length check.

``T_left_right`` maps right-camera points into the left camera. It is solved by least squares
over every pair with each camera's own lens model (``stereo_solve``), so any model pair works:
pinhole, rational (all eight coefficients) and fisheye, mixed or not.

Uncertainty, three parts (each kept in the result, so a user sees which one dominates):

- formal: the corner noise the residuals imply, through the fit's Jacobian; it knows only
  independent corner noise;
- leave-out: the spread of re-solves with each group of pairs left out (a delete-a-group
  jackknife, leave-one-out up to 20 pairs). It also sees what varies from pair to pair and the
  model leaves out: a poorly synchronised or bad pair, a bent board, a lens the model does not
  quite fit;
- intrinsics: the fixed intrinsics' own covariance, when given, propagated through the fit.
  An error of the intrinsics moves every pair alike, so neither of the others can show it.

Per axis, the reported variance is the leave-out one where it exceeds the formal one by more
than the jackknife's own scatter explains (``handeye_uncertainty.significant_ratio``: its 95 %
chi-square quantile; taking the larger every time overstates the 1-sigma on clean data), else
the formal one; plus the intrinsics' share. A warning says when the spread dominates.

The square-length check (``stereo_check``) triangulates the board through the result: the
cameras' rays must meet to within the corner noise, and the board must come out its size to
within the check's own uncertainty (which includes the baseline's 1-sigma).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.calibration.bundle import sigma_mm_deg
from service.calibration.handeye_uncertainty import significant_ratio
from service.calibration.stereo_check import (
    MIN_COMMON_CORNERS,
    SquareCheck,
    square_length_check,
)
from service.calibration.stereo_solve import (
    PairObservation,
    StereoFit,
    fit_stereo,
    intrinsics_covariance,
    jackknife,
    pose_delta,
)
from service.errors import BadInput
from service.geometry import invert, rotation_angle_rad
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, board_pose
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]

MIN_PAIRS = 3
#: pairs the jackknife needs (each leave-out re-solve keeps at least MIN_PAIRS)
MIN_JACKKNIFE_PAIRS = 4
#: a spread over pairs this many times the formal 1-sigma is worth a warning
SPREAD_WARNING_RATIO = 2.0


@dataclass(frozen=True, slots=True, kw_only=True)
class StereoResult:
    """``T_left_right`` with its 1-sigma per axis: translation (3,) mm in the left camera's
    frame, rotation (3,) deg about the right camera's axes (a right perturbation).

    sigma_*: the reported values (module docstring) from formal_* (corner noise through the
    Jacobian), leave_out_* (the jackknife over pairs; NaN with too few pairs) and
    intrinsics_* (the given intrinsics covariances propagated; zero without them).
    used_pairs: indices of the input pairs that entered the solve; pair_rms_px: their rms.
    """

    T_left_right: Array = field(repr=False)
    rms_px: float
    n_pairs: int
    square: SquareCheck
    sigma_t_mm: Array = field(repr=False)
    sigma_r_deg: Array = field(repr=False)
    sigma_baseline_mm: float
    formal_sigma_t_mm: Array = field(repr=False)
    formal_sigma_r_deg: Array = field(repr=False)
    leave_out_sigma_t_mm: Array = field(repr=False)
    leave_out_sigma_r_deg: Array = field(repr=False)
    leave_out_groups: int
    intrinsics_sigma_t_mm: Array = field(repr=False)
    intrinsics_sigma_r_deg: Array = field(repr=False)
    sigma_px: float
    rms_left_px: float
    rms_right_px: float
    used_pairs: tuple[int, ...]
    pair_rms_px: tuple[float, ...]
    warnings: tuple[str, ...] = ()

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T_left_right[:3, 3]))

    @property
    def sigma_translation_mm(self) -> float:
        """RMS length of the translation error the reported 1-sigma implies."""
        return float(np.linalg.norm(self.sigma_t_mm))

    @property
    def sigma_rotation_deg(self) -> float:
        """RMS angle of the rotation error the reported 1-sigma implies."""
        return float(np.linalg.norm(self.sigma_r_deg))

    def to_json(self) -> dict[str, Any]:
        def nan_none(a: Array) -> list[float | None]:
            return [None if not np.isfinite(v) else float(v) for v in a]

        return {
            "T_left_right": {"matrix": self.T_left_right.tolist()},
            "baseline_m": self.baseline_m,
            "rms_px": self.rms_px,
            "rms_left_px": self.rms_left_px,
            "rms_right_px": self.rms_right_px,
            "sigma_px": self.sigma_px,
            "n_pairs": self.n_pairs,
            "used_pairs": list(self.used_pairs),
            "pair_rms_px": list(self.pair_rms_px),
            "sigma": {
                "translation_mm": self.sigma_t_mm.tolist(),
                "rotation_deg": self.sigma_r_deg.tolist(),
                "baseline_mm": self.sigma_baseline_mm,
                "translation_norm_mm": self.sigma_translation_mm,
                "rotation_norm_deg": self.sigma_rotation_deg,
                "frames": "translation in the left camera, rotation about the right camera",
                "formal": {
                    "translation_mm": self.formal_sigma_t_mm.tolist(),
                    "rotation_deg": self.formal_sigma_r_deg.tolist(),
                },
                "leave_out": {
                    "translation_mm": nan_none(self.leave_out_sigma_t_mm),
                    "rotation_deg": nan_none(self.leave_out_sigma_r_deg),
                    "groups": self.leave_out_groups,
                },
                "intrinsics": {
                    "translation_mm": self.intrinsics_sigma_t_mm.tolist(),
                    "rotation_deg": self.intrinsics_sigma_r_deg.tolist(),
                },
            },
            "square_length_check": self.square.to_json(),
            "warnings": list(self.warnings),
        }


def _observations(
    left: CameraModel,
    right: CameraModel,
    pairs: Sequence[tuple[CharucoDetection, CharucoDetection]],
    spec: CharucoSpec,
) -> tuple[list[int], list[PairObservation], list[tuple[Array, Array]]]:
    """The usable pairs: indices, observations and each camera's PnP board pose."""
    obj = spec.corners_board()
    used: list[int] = []
    obs: list[PairObservation] = []
    poses: list[tuple[Array, Array]] = []
    for i, (a, b) in enumerate(pairs):
        if a.n_corners < MIN_COMMON_CORNERS or b.n_corners < MIN_COMMON_CORNERS:
            continue
        try:
            Tl = board_pose(a, spec, left).T_camera_board
            Tr = board_pose(b, spec, right).T_camera_board
        except ValueError:
            continue  # collinear corners: no pose from this pair
        used.append(i)
        obs.append(
            PairObservation(
                obj_left=obj[a.ids],
                px_left=a.corners_px,
                obj_right=obj[b.ids],
                px_right=b.corners_px,
            )
        )
        poses.append((Tl, Tr))
    return used, obs, poses


def _initial(
    left: CameraModel,
    right: CameraModel,
    obs: Sequence[PairObservation],
    poses: Sequence[tuple[Array, Array]],
) -> tuple[Array, list[Array]]:
    """T_left_right: the medoid of the per-pair T_left_board @ inv(T_right_board) (robust to a
    flipped PnP); each board: the left or the right camera's pose, whichever reprojects better
    in both cameras."""
    cands = [Tl @ invert(Tr) for Tl, Tr in poses]
    n = len(cands)
    cost = np.zeros(n)
    for i in range(n):
        # distance in units of 10 mrad and 10 mm
        d = [
            (
                rotation_angle_rad(cands[i][:3, :3], cands[j][:3, :3])
                + float(np.linalg.norm(cands[i][:3, 3] - cands[j][:3, 3]))
            )
            / 0.01
            for j in range(n)
        ]
        cost[i] = float(np.median(d))
    T_lr = cands[int(np.argmin(cost))]
    T_rl = invert(T_lr)
    boards: list[Array] = []
    for o, (Tl, Tr) in zip(obs, poses, strict=True):
        best, best_e = Tl, np.inf
        for B in (Tl, T_lr @ Tr):
            el = left.project(o.obj_left @ B[:3, :3].T + B[:3, 3]) - o.px_left
            Br = T_rl @ B
            er = right.project(o.obj_right @ Br[:3, :3].T + Br[:3, 3]) - o.px_right
            e = float(np.nanmedian(np.abs(np.vstack([el, er]))))
            if np.isfinite(e) and e < best_e:
                best, best_e = B, e
        boards.append(best)
    return T_lr, boards


def _baseline_sigma_mm(fit: StereoFit, deltas: Array | None) -> tuple[float, float]:
    """(formal, leave-out) 1-sigma of |t| in mm (leave-out NaN without deltas)."""
    t = fit.T_left_right[:3, 3]
    u = t / max(float(np.linalg.norm(t)), 1e-12)
    formal = float(np.sqrt(max(float(u @ fit.cov_formal[:3, :3] @ u), 0.0))) * 1000.0
    if deltas is None:
        return formal, float("nan")
    g = deltas.shape[0]
    b = np.linalg.norm(t[None, :] + deltas[:, :3], axis=1)
    return formal, float(np.sqrt((g - 1) / g * np.sum((b - b.mean()) ** 2))) * 1000.0


def stereo_calibrate(
    left: CameraModel,
    right: CameraModel,
    pairs: Sequence[tuple[CharucoDetection, CharucoDetection]],
    spec: CharucoSpec,
    *,
    n_sigma: float = 3.0,
    max_groups: int = 20,
    leave_out: bool = True,
    intrinsics_cov: tuple[Array | None, Array | None] = (None, None),
) -> StereoResult:
    """``T_left_right`` from synchronized pairs, intrinsics fixed, any two lens models.

    A pair counts when each camera sees at least 6 corners (not necessarily the same ones).
    ``n_sigma``: the square-length check's tolerance in its own sigmas; ``max_groups``: the
    jackknife's groups (leave-one-out up to that many pairs); ``leave_out`` False skips the
    jackknife (the 1-sigma is then the formal one). ``intrinsics_cov``: each camera's (P, P)
    intrinsics covariance (``IntrinsicsResult.covariance``, ``PARAM_NAMES`` order) when known,
    propagated into the 1-sigma (the intrinsics stay fixed). Raises BadInput with fewer than 3
    usable pairs.
    """
    used, obs, poses = _observations(left, right, pairs, spec)
    if len(used) < MIN_PAIRS:
        raise BadInput(
            f"{len(used)} pairs show the board with at least {MIN_COMMON_CORNERS} corners in both "
            f"cameras; stereo needs {MIN_PAIRS} or more"
        )
    T0, boards0 = _initial(left, right, obs, poses)
    try:
        fit = fit_stereo(left, right, obs, T0, boards0)
    except ValueError as e:
        raise BadInput(f"stereo cannot be solved from these pairs: {e}") from e
    warnings: list[str] = []
    f_t, f_r = sigma_mm_deg(fit.cov_formal)
    deltas: Array | None = None
    groups = 0
    if not leave_out:
        j_t, j_r = np.full(3, np.nan), np.full(3, np.nan)
    elif len(used) >= MIN_JACKKNIFE_PAIRS:
        cov_jk, deltas = jackknife(left, right, obs, fit, max_groups=max_groups)
        groups = int(deltas.shape[0])
        j_t, j_r = sigma_mm_deg(cov_jk)
    else:
        j_t, j_r = np.full(3, np.nan), np.full(3, np.nan)
        warnings.append(
            f"only {len(used)} pairs: no leave-out spread, the 1-sigma is the formal one "
            f"(corner noise only); use {MIN_JACKKNIFE_PAIRS} or more pairs"
        )
    # per axis: the leave-out variance where it exceeds the formal one by more than its own
    # scatter explains (as hand-eye's), else the formal one; plus the intrinsics' share
    lim = significant_ratio(groups) if deltas is not None else float("inf")
    use_jk = (
        np.nan_to_num(np.concatenate([j_t, j_r]) ** 2, nan=0.0)
        > lim * np.concatenate([f_t, f_r]) ** 2
    )
    cov_i = np.zeros((6, 6))
    if any(c is not None for c in intrinsics_cov):
        try:
            cov_i = intrinsics_covariance(left, right, obs, fit, *intrinsics_cov)
        except ValueError as e:
            raise BadInput(str(e)) from e
    i_t, i_r = sigma_mm_deg(cov_i)
    sel: Array = np.where(use_jk, np.concatenate([j_t, j_r]), np.concatenate([f_t, f_r]))
    s_all = np.sqrt(sel**2 + np.concatenate([i_t, i_r]) ** 2)
    s_t, s_r = s_all[:3], s_all[3:]
    fb, jb = _baseline_sigma_mm(fit, deltas)
    s_b = float(jb if deltas is not None and jb**2 > lim * fb**2 else fb)
    t = fit.T_left_right[:3, 3]
    u = t / max(float(np.linalg.norm(t)), 1e-12)
    s_b = float(np.hypot(s_b, np.sqrt(max(float(u @ cov_i[:3, :3] @ u), 0.0)) * 1000.0))
    if deltas is not None:
        k = max(
            float(np.linalg.norm(j_t)) / max(float(np.linalg.norm(f_t)), 1e-12),
            float(np.linalg.norm(j_r)) / max(float(np.linalg.norm(f_r)), 1e-12),
        )
        if np.any(use_jk) and k > SPREAD_WARNING_RATIO:
            warnings.append(
                f"the spread over pairs is {k:.1f}x what the corner noise explains (intrinsics "
                "error, unsynchronised or bad pairs, a bent board): the 1-sigma reported is "
                "that spread"
            )
    pair_rms = fit.pair_rms_px()
    med = float(np.median(pair_rms))
    for i, r in zip(used, pair_rms, strict=True):
        if r > 3.0 * med and r > 0.5:
            warnings.append(f"pair {i}: rms {r:.2f} px, over 3x the median {med:.2f} px")
    square = square_length_check(
        left,
        right,
        fit.T_left_right,
        [pairs[i] for i in used],
        spec,
        sigma_baseline_m=s_b / 1000.0,
        n_sigma=n_sigma,
    )
    rl = np.concatenate(fit.residuals_left)
    rr = np.concatenate(fit.residuals_right)
    return StereoResult(
        T_left_right=fit.T_left_right,
        rms_px=fit.rms_px,
        n_pairs=len(used),
        square=square,
        sigma_t_mm=s_t,
        sigma_r_deg=s_r,
        sigma_baseline_mm=s_b,
        formal_sigma_t_mm=f_t,
        formal_sigma_r_deg=f_r,
        leave_out_sigma_t_mm=j_t,
        leave_out_sigma_r_deg=j_r,
        leave_out_groups=groups,
        intrinsics_sigma_t_mm=i_t,
        intrinsics_sigma_r_deg=i_r,
        sigma_px=fit.sigma_px,
        rms_left_px=float(np.sqrt(np.mean(np.sum(rl**2, axis=1)))),
        rms_right_px=float(np.sqrt(np.mean(np.sum(rr**2, axis=1)))),
        used_pairs=tuple(used),
        pair_rms_px=tuple(float(r) for r in pair_rms),
        warnings=tuple(warnings),
    )


__all__ = [
    "MIN_COMMON_CORNERS",
    "MIN_PAIRS",
    "SquareCheck",
    "StereoResult",
    "pose_delta",
    "square_length_check",
    "stereo_calibrate",
]
