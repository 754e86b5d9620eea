"""Stereo extrinsics by least squares over every pair, each camera through its own lens model.

Unknowns: ``T_left_right`` and one board pose ``T_left_board_i`` per pair; the intrinsics are
fixed. Pair i's left corners are projected from ``T_left_board_i``, its right corners from
``inv(T_left_right) @ T_left_board_i``, each by its own camera's projection (pinhole, rational
or fisheye, in any combination), so no distortion term is dropped and mixed pairs (a fisheye
beside a pinhole) need nothing special. OpenCV's ``stereoCalibrate`` and
``fisheye.stereoCalibrate`` each handle one family and, without ``CALIB_RATIONAL_MODEL``, the
former drops k4-k6.

Poses are parametrised as right perturbations ``[R0 Exp(dr) | t0 + dt]`` (dt in metres in the
parent frame, dr in radians about the pose's own axes) and re-based after every accepted
step, so each Jacobian is taken at zero perturbation and is exact. Levenberg-Marquardt on the
dense normal equations ((6 + 6 n_pairs) unknowns: a few hundred at most), with a robust
``soft_l1`` loss at ``f_scale_px`` (iteratively reweighted). The formal covariance is
sigma_px^2 (J^T W J)^-1 at the solution, sigma_px the per-axis corner noise the residuals imply.

``jackknife`` re-solves with each group of pairs left out: the spread of those solutions is
what the data say about error the corner noise does not explain (intrinsics error, a bad
pair, unsynchronised frames, a bent board), which the formal covariance cannot see.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from service.calibration.bundle import ChainObservation, view_residual_jacobians
from service.vision.camera import CameraModel

Array = NDArray[np.float64]

_EYE = np.eye(4)


@dataclass(frozen=True, slots=True, kw_only=True)
class PairObservation:
    """One synchronized pair: board-frame corners and their pixels in each camera.

    obj_left: (N, 3), px_left: (N, 2); obj_right: (M, 3), px_right: (M, 2). The corner sets
    need not be the same: every corner a camera sees counts.
    """

    obj_left: Array = field(repr=False)
    px_left: Array = field(repr=False)
    obj_right: Array = field(repr=False)
    px_right: Array = field(repr=False)


@dataclass(frozen=True, slots=True, kw_only=True)
class StereoFit:
    """The least-squares solution.

    cov_formal: (6, 6) of T_left_right's (dt [m], left frame; dr [rad], right camera axes);
    residuals_left / residuals_right: per pair (N_i, 2) projected - detected; sigma_px: the
    per-axis corner noise the residuals imply; f_scale_px: the robust loss's scale.
    """

    T_left_right: Array = field(repr=False)
    T_left_board: tuple[Array, ...] = field(repr=False)
    cov_formal: Array = field(repr=False)
    residuals_left: tuple[Array, ...] = field(repr=False)
    residuals_right: tuple[Array, ...] = field(repr=False)
    sigma_px: float
    f_scale_px: float
    n_iterations: int

    @property
    def rms_px(self) -> float:
        """sqrt(mean |r|^2) over every corner of both cameras (OpenCV's rms)."""
        r = np.concatenate([*self.residuals_left, *self.residuals_right])
        return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))

    def pair_rms_px(self) -> Array:
        """(n_pairs,) rms over each pair's corners in both cameras."""
        return np.array(
            [
                np.sqrt(np.mean(np.sum(np.vstack([a, b]) ** 2, axis=1)))
                for a, b in zip(self.residuals_left, self.residuals_right, strict=True)
            ]
        )


def _exp(r: Array) -> Array:
    R, _ = cv2.Rodrigues(np.asarray(r, dtype=np.float64).reshape(3, 1))
    return np.asarray(R, dtype=np.float64)


def _log(R: Array) -> Array:
    r, _ = cv2.Rodrigues(np.asarray(R, dtype=np.float64))
    return np.asarray(r, dtype=np.float64).reshape(3)


def perturb(T0: Array, d: Array) -> Array:
    """``[R0 Exp(d[3:]) | t0 + d[:3]]``."""
    T = T0.copy()
    T[:3, :3] = T0[:3, :3] @ _exp(d[3:6])
    T[:3, 3] = T0[:3, 3] + d[:3]
    return T


def pose_delta(T_ref: Array, T: Array) -> Array:
    """(6,) the perturbation d with ``perturb(T_ref, d) == T``: (t - t_ref, Log(R_ref^T R))."""
    return np.concatenate([T[:3, 3] - T_ref[:3, 3], _log(T_ref[:3, :3].T @ T[:3, :3])])


class _Problem:
    """Residuals and normal equations; parameters [T_left_right 6][board_i 6 each]."""

    def __init__(
        self, left: CameraModel, right: CameraModel, pairs: Sequence[PairObservation]
    ) -> None:
        self.cams = (left, right)
        self.obs = [
            (
                ChainObservation(camera=0, pose=0, link="same", obj=p.obj_left, px=p.px_left),
                ChainObservation(camera=1, pose=0, link="same", obj=p.obj_right, px=p.px_right),
            )
            for p in pairs
        ]
        self.n = 6 + 6 * len(pairs)
        self.m = sum(2 * (a.obj.shape[0] + b.obj.shape[0]) for a, b in self.obs)

    def residuals(self, T_lr: Array, boards: Sequence[Array]) -> list[tuple[Array, Array]]:
        """Per pair ((N, 2), (M, 2)) projected - detected; a point behind a camera gives 1e3."""
        out = []
        T_rl = np.linalg.inv(T_lr)
        for (ol, orr), B in zip(self.obs, boards, strict=True):
            res = []
            for cam, o, T_cb in ((self.cams[0], ol, B), (self.cams[1], orr, T_rl @ B)):
                px = cam.project(o.obj @ T_cb[:3, :3].T + T_cb[:3, 3])
                r = px - o.px
                r[~np.isfinite(r)] = 1e3
                res.append(r)
            out.append((res[0], res[1]))
        return out

    def normal_equations(
        self, T_lr: Array, boards: Sequence[Array], f_scale: float
    ) -> tuple[Array, Array, float]:
        """H = J^T W J (n, n), g = J^T W r (n,) and the robust cost, W the IRLS weights
        rho'((r / f)^2) of soft_l1."""
        H = np.zeros((self.n, self.n))
        g = np.zeros(self.n)
        cost = 0.0
        for i, ((ol, orr), B) in enumerate(zip(self.obs, boards, strict=True)):
            b = 6 + 6 * i
            rl, _, Jbl, _ = view_residual_jacobians(
                self.cams[0], _EYE, _EYE, "same", B, ol, robot=False
            )
            rr, Jc, Jbr, _ = view_residual_jacobians(
                self.cams[1], T_lr, _EYE, "same", B, orr, robot=False
            )
            wl, cl = _soft_l1(rl, f_scale)
            wr, cr = _soft_l1(rr, f_scale)
            cost += cl + cr
            H[b : b + 6, b : b + 6] += (Jbl * wl[:, None]).T @ Jbl + (Jbr * wr[:, None]).T @ Jbr
            g[b : b + 6] += Jbl.T @ (wl * rl) + Jbr.T @ (wr * rr)
            Jcw = (Jc * wr[:, None]).T
            H[:6, :6] += Jcw @ Jc
            H[:6, b : b + 6] += Jcw @ Jbr
            H[b : b + 6, :6] += (Jcw @ Jbr).T
            g[:6] += Jcw @ rr
        return H, g, cost

    def cost(self, T_lr: Array, boards: Sequence[Array], f_scale: float) -> float:
        total = 0.0
        for rl, rr in self.residuals(T_lr, boards):
            total += _soft_l1(rl.reshape(-1), f_scale)[1] + _soft_l1(rr.reshape(-1), f_scale)[1]
        return total


def _soft_l1(r: Array, f: float) -> tuple[Array, float]:
    """IRLS weights (len(r),) and the cost sum f^2 rho(z), rho(z) = 2 (sqrt(1 + z) - 1)."""
    z = (r / f) ** 2
    s = np.sqrt(1.0 + z)
    return 1.0 / s, float(f * f * np.sum(2.0 * (s - 1.0)))


def _lm(
    prob: _Problem, T_lr: Array, boards: list[Array], f_scale: float, max_iter: int
) -> tuple[Array, list[Array], int]:
    lam = 1e-4
    it = 0
    H, g, cost = prob.normal_equations(T_lr, boards, f_scale)
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is returned)
        D = np.diag(np.maximum(np.diag(H), 1e-12))
        try:
            step = np.linalg.solve(H + lam * D, -g)
        except np.linalg.LinAlgError:
            lam *= 10.0
            continue
        T_new = perturb(T_lr, step[:6])
        b_new = [perturb(B, step[6 + 6 * k : 12 + 6 * k]) for k, B in enumerate(boards)]
        new_cost = prob.cost(T_new, b_new, f_scale)
        if new_cost <= cost:
            # converged: the step moves nothing by a nanometre / nanoradian, or the cost by
            # a part in 1e10
            small = np.max(np.abs(step)) < 1e-9 or cost - new_cost <= 1e-10 * max(cost, 1e-30)
            T_lr, boards = T_new, b_new
            lam = max(lam / 10.0, 1e-9)
            H, g, cost = prob.normal_equations(T_lr, boards, f_scale)
            if small:
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                break
    return T_lr, boards, it


def fit_stereo(
    left: CameraModel,
    right: CameraModel,
    pairs: Sequence[PairObservation],
    T_left_right0: Array,
    T_left_board0: Sequence[Array],
    *,
    f_scale_px: float | None = None,
    max_iter: int = 60,
) -> StereoFit:
    """Refine ``T_left_right`` and the board poses from initial values.

    ``f_scale_px`` None: two passes, the first at 3x a robust spread of the initial residuals,
    the second at 3x the corner noise of the first (residuals beyond that are down-weighted).
    Given: one pass at that scale (what the jackknife's re-solves use).
    """
    prob = _Problem(left, right, pairs)
    if prob.m <= prob.n:
        raise ValueError(f"{prob.m // 2} corners cannot determine {prob.n} parameters")
    T_lr = np.asarray(T_left_right0, dtype=np.float64)
    boards = [np.asarray(B, dtype=np.float64) for B in T_left_board0]
    iters = 0
    if f_scale_px is None:
        r0 = np.concatenate([np.vstack(p).reshape(-1) for p in prob.residuals(T_lr, boards)])
        scales = [3.0 * max(1.4826 * float(np.median(np.abs(r0))), 0.02)]
    else:
        scales = [f_scale_px]
    f = scales[0]
    for k in range(2 if f_scale_px is None else 1):
        T_lr, boards, n_it = _lm(prob, T_lr, boards, f, max_iter)
        iters += n_it
        if k == 0 and f_scale_px is None:
            f = 3.0 * max(_sigma(prob, T_lr, boards), 1e-3)
    sigma = _sigma(prob, T_lr, boards)
    H, _, _ = prob.normal_equations(T_lr, boards, f)
    cov = _marginal_cov(H) * sigma**2
    res = prob.residuals(T_lr, boards)
    return StereoFit(
        T_left_right=T_lr,
        T_left_board=tuple(boards),
        cov_formal=cov,
        residuals_left=tuple(a for a, _ in res),
        residuals_right=tuple(b for _, b in res),
        sigma_px=sigma,
        f_scale_px=f,
        n_iterations=iters,
    )


def _sigma(prob: _Problem, T_lr: Array, boards: Sequence[Array]) -> float:
    """Per-axis corner noise: the residuals over their degrees of freedom."""
    r = np.concatenate([np.vstack(p).reshape(-1) for p in prob.residuals(T_lr, boards)])
    return float(np.sqrt(r @ r / max(prob.m - prob.n, 1)))


def _marginal_cov(H: Array) -> Array:
    """(6, 6) the T_left_right block of H^-1 (the board poses marginalised: Schur complement)."""
    A, Bm, C = H[:6, :6], H[:6, 6:], H[6:, 6:]
    try:
        # C is block diagonal (one 6x6 per board): invert block by block
        n = C.shape[0] // 6
        S = A.copy()
        for k in range(n):
            s = slice(6 * k, 6 * k + 6)
            S -= Bm[:, s] @ np.linalg.solve(C[s, s], Bm[:, s].T)
        return np.asarray(np.linalg.inv(S), dtype=np.float64)
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.inf)


def jackknife(
    left: CameraModel,
    right: CameraModel,
    pairs: Sequence[PairObservation],
    fit: StereoFit,
    *,
    max_groups: int = 20,
) -> tuple[Array, Array]:
    """Delete-a-group jackknife of T_left_right over the pairs.

    The pairs are dealt into g = min(n_pairs, ``max_groups``) groups (pair i to group i % g;
    g = n_pairs is leave-one-out); each group is left out in turn and the rest re-solved from
    ``fit``. Returns the (6, 6) jackknife covariance (g - 1) / g sum (d_j - mean d)(d_j - mean d)^T
    of the deltas d_j = ``pose_delta(fit.T_left_right, T_j)``, and the (g, 6) deltas.
    """
    n = len(pairs)
    g = min(n, max_groups)
    if g < 3:
        raise ValueError("a jackknife over pairs needs at least 3 pairs")
    deltas = np.zeros((g, 6))
    for j in range(g):
        keep = [i for i in range(n) if i % g != j]
        sub = fit_stereo(
            left,
            right,
            [pairs[i] for i in keep],
            fit.T_left_right,
            [fit.T_left_board[i] for i in keep],
            f_scale_px=fit.f_scale_px,
            max_iter=30,
        )
        deltas[j] = pose_delta(fit.T_left_right, sub.T_left_right)
    d = deltas - deltas.mean(axis=0)
    return (g - 1) / g * (d.T @ d), deltas


def _intrinsics_jacobian(camera: CameraModel, p_cam: Array) -> Array:
    """(2N, P) d pixel / d intrinsics in ``PARAM_NAMES`` order (fx, fy, cx, cy, distortion...)
    at camera-frame points (N, 3); rows (u0, v0, u1, v1, ...)."""
    obj = p_cam.reshape(-1, 1, 3)
    zero = np.zeros(3)
    if camera.model == "fisheye":
        _, J = cv2.fisheye.projectPoints(obj, zero, zero, camera.K, camera.dist.reshape(1, 4))
        return np.asarray(J, dtype=np.float64)[:, :8]  # f(2), c(2), k(4), rvec, tvec, alpha
    _, J = cv2.projectPoints(obj, zero, zero, camera.K, camera.dist)
    return np.asarray(J, dtype=np.float64)[:, 6:]  # rvec(3), tvec(3), f(2), c(2), dist


def intrinsics_covariance(
    left: CameraModel,
    right: CameraModel,
    pairs: Sequence[PairObservation],
    fit: StereoFit,
    cov_left: Array | None,
    cov_right: Array | None,
) -> Array:
    """(6, 6) covariance of T_left_right from the fixed intrinsics' own uncertainty.

    To first order the solution moves by dx = -H^-1 J_x^T W J_theta dtheta when the intrinsics
    move by dtheta (H = J_x^T W J_x, the fit's weighted normal matrix), so each camera's
    (P, P) covariance (``PARAM_NAMES`` order, as ``IntrinsicsResult.covariance``) maps to
    A C A^T. A wrong focal length or principal point moves every pair alike, which neither the
    residuals nor a leave-out spread can show.
    """
    prob = _Problem(left, right, pairs)
    H, _, _ = prob.normal_equations(fit.T_left_right, list(fit.T_left_board), fit.f_scale_px)
    try:
        Hinv_top = np.linalg.solve(H, np.eye(prob.n)[:, :6]).T  # (6, n) rows of H^-1
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.inf)
    out = np.zeros((6, 6))
    T_rl = np.linalg.inv(fit.T_left_right)
    for side, cam, cov in ((0, left, cov_left), (1, right, cov_right)):
        if cov is None:
            continue
        C = np.asarray(cov, dtype=np.float64)
        B = np.zeros((prob.n, C.shape[0]))  # J_x^T W J_theta
        for i, ((ol, orr), Bd) in enumerate(zip(prob.obs, fit.T_left_board, strict=True)):
            o, T_cb = (ol, Bd) if side == 0 else (orr, T_rl @ Bd)
            r, Jc, Jb, _ = view_residual_jacobians(
                cam, _EYE if side == 0 else fit.T_left_right, _EYE, "same", Bd, o, robot=False
            )
            w, _ = _soft_l1(r, fit.f_scale_px)
            Jt = _intrinsics_jacobian(cam, o.obj @ T_cb[:3, :3].T + T_cb[:3, 3])
            if Jt.shape[1] != C.shape[0]:
                raise ValueError(
                    f"intrinsics covariance is {C.shape[0]}x{C.shape[0]}; a {cam.model} camera "
                    f"has {Jt.shape[1]} parameters"
                )
            Jtw = Jt * w[:, None]
            b = 6 + 6 * i
            B[b : b + 6] += Jb.T @ Jtw
            if side == 1:
                B[:6] += Jc.T @ Jtw
        A = -Hinv_top @ B  # (6, P)
        out += A @ C @ A.T
    return out
