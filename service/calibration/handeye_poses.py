"""Hand-eye from pose pairs (robot pose, board pose in the camera) when no images come with them.

MoveIt Calibration and many robot stacks record exactly this: per sample, ``T_base_ee`` and the
target's pose ``T_camera_board`` their own detector estimated. The chain is the one of
``handeye``: ``T_camera_board_i = inv(X) @ M_i @ Z``. Every closed-form method of OpenCV gives an
initial (X, Z); a robust least-squares fit over the samples' pose residuals refines it. Each
residual is 6-D, (predicted - measured translation in the camera frame [m], the rotation between
them [rad] about the board's axes); its noise is estimated from the residuals themselves (one
sigma for translation, one for rotation, scaled so each part's chi^2 per degree of freedom is 1)
plus the robot's FK accuracy propagated through the chain. The uncertainty has the components of
``handeye_uncertainty``: formal (the sample noise the residuals imply), FK, and leave-k-out.

Unlike the image solve there is no corner-level correlation to hide: one sample is one
measurement, so the formal figure should already agree with the leave-k-out spread; a real set
where it does not says the samples' errors are not alike (some views much worse than others).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from service.calibration.bundle import Loss, robust_weights
from service.calibration.handeye import (
    METHODS,
    DegenerateHandEye,
    HandEyeUnknowns,
    Setup,
    check_motion,
    closed_form,
    robot_motions,
)
from service.calibration.handeye_uncertainty import (
    LeaveKOut,
    PoseUncertainty,
    combine_X_Z,
    default_k,
    jackknife,
)
from service.errors import BadInput
from service.geometry import GeometryError, validate_T

Array = NDArray[np.float64]
F_SCALE_SIGMA = 3.0


@dataclass(frozen=True, slots=True, kw_only=True)
class PoseHandEyeResult(HandEyeUnknowns):
    """Hand-eye from pose pairs: X, Z as in ``handeye``; residuals (M, 6) per sample.

    sigma_sample_mm / sigma_sample_deg: the per-axis noise of one sample the residuals imply;
    rms_mm / rms_deg: the residuals' RMS translation length and rotation angle.
    """

    _samples: ClassVar[str] = "samples"

    setup: Setup
    method: str
    X: Array = field(repr=False)
    Z: Array = field(repr=False)
    residuals: Array = field(repr=False)
    rms_mm: float
    rms_deg: float
    sigma_sample_mm: float
    sigma_sample_deg: float
    uncertainty_X: PoseUncertainty
    uncertainty_Z: PoseUncertainty
    leave_k_out: LeaveKOut | None
    initial: tuple[tuple[str, Array], ...] = field(repr=False)
    robot_sigma_mm: float | None
    robot_sigma_deg: float | None

    def to_json(self) -> dict[str, Any]:
        return {
            "setup": self.setup,
            "method": self.method,
            self.x_name: {"matrix": self.X.tolist()},
            self.z_name: {"matrix": self.Z.tolist()},
            "rms_mm": self.rms_mm,
            "rms_deg": self.rms_deg,
            "uncertainty": {
                self.x_name: self.uncertainty_X.total.to_json(),
                self.z_name: self.uncertainty_Z.total.to_json(),
            },
            "uncertainty_components": {
                self.x_name: self.uncertainty_X.to_json(),
                self.z_name: self.uncertainty_Z.to_json(),
                "sample_sigma": {
                    "translation_mm": self.sigma_sample_mm,
                    "rotation_deg": self.sigma_sample_deg,
                },
                "fk_accuracy": {
                    "translation_mm": self.robot_sigma_mm,
                    "rotation_deg": self.robot_sigma_deg,
                },
                "leave_k_out": None if self.leave_k_out is None else self.leave_k_out.to_json(),
            },
            "warnings": self.warnings,
        }


def _exp(r: Array) -> Array:
    R, _ = cv2.Rodrigues(np.asarray(r, dtype=np.float64).reshape(3, 1))
    return np.asarray(R, dtype=np.float64)


def _perturb(T0: Array, d: Array) -> Array:
    """[R0 Exp(dr) | t0 + dt] of (4, 4) T0, or of each of (n, 4, 4) T0 by the same d."""
    T = T0.copy()
    T[..., :3, :3] = T0[..., :3, :3] @ _exp(d[3:6])
    T[..., :3, 3] = T0[..., :3, 3] + d[:3]
    return T


def _inv(T: Array) -> Array:
    """Inverse of (..., 4, 4) rigid transforms."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def _residuals(X: Array, M: Array, Z: Array, C: Array) -> Array:
    """(n, 6) predicted - measured over (n, 4, 4) M and C: translation (camera frame, m),
    rotation (board axes, rad)."""
    P = _inv(X) @ M @ Z
    dR = np.swapaxes(C[:, :3, :3], -1, -2) @ P[:, :3, :3]
    return np.concatenate([P[:, :3, 3] - C[:, :3, 3], Rotation.from_matrix(dR).as_rotvec()], axis=1)


def _jacobians(
    X: Array, M: Array, Z: Array, C: Array, robot_on: bool, eye_to_hand: bool
) -> tuple[Array, Array, Array]:
    """Residuals (n, 6), d/d [X, Z] perturbations (n, 6, 12), d/d robot pose (n, 6, 6).

    Central differences, every sample at once (a sample's residual depends on its own robot
    pose only, so one perturbation of all of them gives every sample's column).
    """
    h = 1e-6
    r0 = _residuals(X, M, Z, C)
    n = M.shape[0]
    J = np.zeros((n, 6, 12))
    Jm = np.zeros((n, 6, 6))
    P = M if eye_to_hand else _inv(M)
    for a in range(6):
        e = np.zeros(6)
        e[a] = h
        J[:, :, a] = (
            _residuals(_perturb(X, e), M, Z, C) - _residuals(_perturb(X, -e), M, Z, C)
        ) / (2 * h)
        J[:, :, 6 + a] = (
            _residuals(X, M, _perturb(Z, e), C) - _residuals(X, M, _perturb(Z, -e), C)
        ) / (2 * h)
        if robot_on:
            Pp, Pm = _perturb(P, e), _perturb(P, -e)
            if not eye_to_hand:
                Pp, Pm = _inv(Pp), _inv(Pm)
            Jm[:, :, a] = (_residuals(X, Pp, Z, C) - _residuals(X, Pm, Z, C)) / (2 * h)
    return r0, J, Jm


class _Fit:
    """Robust fit of (X, Z) over pose residuals whitened by (sample noise + FK) per sample."""

    def __init__(
        self,
        motions: Sequence[Array],
        C: Sequence[Array],
        eye_to_hand: bool,
        robot_sigma: tuple[float, float] | None,
        loss: Loss,
    ) -> None:
        self.motions = np.stack([np.asarray(M, dtype=np.float64) for M in motions])
        self.C = np.stack([np.asarray(c, dtype=np.float64) for c in C])
        self.eye_to_hand = eye_to_hand
        self.D = (
            None
            if robot_sigma is None
            else np.array([robot_sigma[0] ** 2] * 3 + [robot_sigma[1] ** 2] * 3)
        )
        self.loss = loss
        self.sample = np.array([1e-3, np.radians(0.1)])  # (m, rad), re-estimated

    def linearise(self, X: Array, Z: Array) -> list[tuple[Array, Array, Array]]:
        """Per sample at (X, Z): residual (6,), J (6, 12) and the FK covariance C_fk (6, 6)."""
        r, J, Jm = _jacobians(X, self.motions, Z, self.C, self.D is not None, self.eye_to_hand)
        if self.D is None:
            C_fk = np.zeros((r.shape[0], 6, 6))
        else:
            C_fk = (Jm * self.D) @ np.swapaxes(Jm, -1, -2)
        return list(zip(r, J, C_fk, strict=True))

    def sample_cov(self) -> Array:
        st, sr = self.sample
        return np.diag([st**2] * 3 + [sr**2] * 3)

    def solve(self, X0: Array, Z0: Array, passes: int = 3) -> tuple[Array, Array]:
        """Fit from (X0, Z0); each pass re-linearises the FK covariance and the sample sigmas.

        A leave-k-out re-solve starts at the full solution with its sigmas: one pass."""
        X, Z = X0, Z0
        for p in range(passes):
            lin = self.linearise(X, Z)
            if passes > 1 or p > 0:
                self._rescale(lin)
            C_s = self.sample_cov()
            Ws = np.linalg.inv(np.linalg.cholesky(C_s + np.stack([c for _, _, c in lin])))

            def fun(x: Array, X: Array = X, Z: Array = Z, Ws: Array = Ws) -> Array:
                r = _residuals(_perturb(X, x[:6]), self.motions, _perturb(Z, x[6:]), self.C)
                return np.asarray(np.einsum("nij,nj->ni", Ws, r).reshape(-1), dtype=np.float64)

            sol = least_squares(
                fun, np.zeros(12), loss=self.loss, f_scale=F_SCALE_SIGMA, x_scale="jac"
            )
            X, Z = _perturb(X, sol.x[:6]), _perturb(Z, sol.x[6:])
        if passes > 1:
            self._rescale(self.linearise(X, Z))
        return X, Z

    def _rescale(self, lin: list[tuple[Array, Array, Array]]) -> None:
        """Scale the sample sigmas so each part's chi^2 per dof is 1 (FK held fixed).

        Each part (translation, rotation) is judged by its own marginal covariance; a fixed
        point iteration, as a variance-component estimate without the redundancy numbers.
        """
        dof = max(3 * len(lin) - 6, 1)
        for _ in range(8):
            C_s = self.sample_cov()
            parts = np.zeros(2)
            for r, _, C_fk in lin:
                S = C_s + C_fk
                for p, sl in enumerate((slice(0, 3), slice(3, 6))):
                    parts[p] += float(r[sl] @ np.linalg.solve(S[sl, sl], r[sl]))
            self.sample = np.clip(self.sample * np.sqrt(parts / dof), 1e-7, None)


def calibrate_handeye_poses(
    T_base_ee: Sequence[Array],
    T_camera_board: Sequence[Array],
    *,
    setup: Setup = "eye-to-hand",
    method: str = "auto",
    robot_sigma_mm: float | None = 0.1,
    robot_sigma_deg: float | None = 0.01,
    leave_out: int | None = None,
    loss: Loss = "soft_l1",
) -> PoseHandEyeResult:
    """Hand-eye from pose pairs (same order): X, Z and their 1-sigma with components.

    Arguments as ``handeye.calibrate_handeye``; ``T_camera_board`` (4, 4) each, the board's pose
    in the camera as the recording's detector estimated it. Raises BadInput (DegenerateHandEye)
    for fewer than 3 samples, parallel rotations or a pose that is not rigid.
    """
    if setup not in ("eye-in-hand", "eye-to-hand"):
        raise BadInput(f"setup must be eye-in-hand or eye-to-hand, got {setup!r}")
    if len(T_base_ee) != len(T_camera_board):
        raise BadInput(f"{len(T_base_ee)} robot poses but {len(T_camera_board)} board poses")
    if leave_out is not None and leave_out < 0:
        raise BadInput(f"leave_out must be 0 (none) or a number of samples, got {leave_out}")
    if (robot_sigma_mm is None) != (robot_sigma_deg is None):
        raise BadInput("give both robot_sigma_mm and robot_sigma_deg, or neither (exact poses)")
    Ts = [np.asarray(T, dtype=np.float64) for T in T_base_ee]
    check_motion(Ts)
    Cs = [np.asarray(C, dtype=np.float64) for C in T_camera_board]
    for i, C in enumerate(Cs):
        try:
            validate_T(C)
        except GeometryError as e:
            raise BadInput(f"board pose {i} is not a rigid transform: {e}") from None
    motions = robot_motions(Ts, setup)
    robot_sigma = None
    if robot_sigma_mm is not None and robot_sigma_deg is not None:
        robot_sigma = (robot_sigma_mm / 1000.0, float(np.radians(robot_sigma_deg)))
    e2h = setup == "eye-to-hand"
    methods = METHODS if method == "auto" else (method,)
    initial: list[tuple[str, Array, Array, float]] = []
    for m in methods:
        try:
            X0, Z0 = closed_form(m, motions, Cs)
        except cv2.error:
            continue
        res = _residuals(X0, np.stack(motions), Z0, np.stack(Cs))
        cost = float(np.median(np.linalg.norm(res[:, :3], axis=1)))
        initial.append((m, X0, Z0, cost if np.isfinite(cost) else np.inf))
    if not initial:
        raise DegenerateHandEye("no hand-eye method found a solution; the poses are degenerate")
    best = min(initial, key=lambda s: s[3])
    fit = _Fit(motions, Cs, e2h, robot_sigma, loss)
    X, Z = fit.solve(best[1], best[2])
    # Sandwich split at the solution, as handeye_uncertainty.chain_covariance_split.
    H = np.zeros((12, 12))
    meat_s = np.zeros((12, 12))
    meat_fk = np.zeros((12, 12))
    C_s = fit.sample_cov()
    for r, J, C_fk in fit.linearise(X, Z):
        W = np.linalg.inv(np.linalg.cholesky(C_s + C_fk))
        w = robust_weights(W @ r, loss, F_SCALE_SIGMA)
        B = W * w[:, None]
        Jw = B @ J
        H += Jw.T @ Jw
        P = Jw.T @ B
        meat_s += P @ C_s @ P.T
        meat_fk += P @ C_fk @ P.T
    A = np.linalg.inv(H)
    cov_s, cov_fk = A @ meat_s @ A, A @ meat_fk @ A
    k = default_k(len(Ts)) if leave_out is None else leave_out
    cov_lko: list[Array] | None = None
    lko: LeaveKOut | None = None
    if k > 0 and len(Ts) // k >= 3:

        def solve(kept: list[int]) -> tuple[Array, Array] | None:
            try:
                check_motion([Ts[i] for i in kept])
            except DegenerateHandEye:
                return None
            f = _Fit([motions[i] for i in kept], [Cs[i] for i in kept], e2h, robot_sigma, loss)
            f.sample = fit.sample.copy()
            return f.solve(X, Z, passes=1)

        try:
            cov_lko, lko = jackknife(len(Ts), k, solve, [X, Z])
        except ValueError:
            cov_lko, lko = None, None
    ux, uz = combine_X_Z(cov_s, cov_fk, cov_lko, lko)
    res = _residuals(X, fit.motions, Z, fit.C)
    return PoseHandEyeResult(
        setup=setup,
        method=best[0],
        X=X,
        Z=Z,
        residuals=res,
        rms_mm=float(np.sqrt(np.mean(np.sum(res[:, :3] ** 2, axis=1)))) * 1000.0,
        rms_deg=float(np.degrees(np.sqrt(np.mean(np.sum(res[:, 3:] ** 2, axis=1))))),
        sigma_sample_mm=float(fit.sample[0]) * 1000.0,
        sigma_sample_deg=float(np.degrees(fit.sample[1])),
        uncertainty_X=ux,
        uncertainty_Z=uz,
        leave_k_out=lko,
        initial=tuple((m, X0) for m, X0, _, _ in initial),
        robot_sigma_mm=robot_sigma_mm,
        robot_sigma_deg=robot_sigma_deg,
    )
