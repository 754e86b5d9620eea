"""The intrinsics refinement after OpenCV's solve: per-corner outlier rejection, a board-warp term,
and the covariance with what the views say beyond the residuals (a leave-views-out spread).

The cost is the squared reprojection error of every inlier corner over the free intrinsics
(PARAM_NAMES order, the held ones excluded), the board's two warp coefficients and each view's
pose, minimised by Levenberg-Marquardt on the normal equations with the poses eliminated (Schur
complement: one (G, G) system for the G global parameters and a (6, 6) one per view).

Board warp (mrcal's two-parameter deformation): a board-frame corner (x, y, 0) sits at height
z = w_x (1 - u^2) + w_y (1 - v^2), u and v its position scaled to [-1, 1] over the corners' extent
along x and y; w_x, w_y in metres, the deflection of the board's centre line along each axis
(0 at the edges). OpenCV's board z points into the board, away from a camera looking at its face.

Outliers: after each convergence, a corner whose residual length exceeds ``outlier_k`` times the
robust per-axis sigma of the inliers (sqrt(median |r|^2 / (2 ln 2)), the median of a 2-D
Gaussian's squared length) is left out, and the fit is redone until the set stops changing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from service.calibration.intrinsics_projection import project_only, project_with_jacobian
from service.vision.camera import ModelName

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: the number of global parameters beyond the intrinsics: the board's two warp coefficients
N_WARP = 2
#: at most this many groups of views in the leave-views-out spread
MAX_GROUPS = 10
#: a view keeps at least this many corners whatever the outlier test says
MIN_VIEW_CORNERS = 6


def warp_basis(obj: Array, extent: tuple[float, float, float, float]) -> Array:
    """(N, 2) d z / d (w_x, w_y) of board points ``obj`` (N, 3); ``extent``: the corners'
    (x_min, x_max, y_min, y_max) in metres."""
    x0, x1, y0, y1 = extent
    u = 2.0 * (obj[:, 0] - x0) / max(x1 - x0, 1e-12) - 1.0
    v = 2.0 * (obj[:, 1] - y0) / max(y1 - y0, 1e-12) - 1.0
    return np.column_stack([1.0 - u**2, 1.0 - v**2])


def intrinsics_vector(K: Array, dist: Array) -> Array:
    """(4 + n,) fx, fy, cx, cy, then the distortion coefficients (PARAM_NAMES order)."""
    return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist])


def _K_dist(theta: Array) -> tuple[Array, Array]:
    K = np.array([[theta[0], 0.0, theta[2]], [0.0, theta[1], theta[3]], [0.0, 0.0, 1.0]])
    return K, np.array(theta[4:], dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Refined:
    """The refined solve.

    theta: (P,) intrinsics (PARAM_NAMES order); warp_m: (2,); rvecs, tvecs: (3,) per view;
    inliers: (N_i,) bool per view; residuals: (N_i, 2) per view, projected - detected, for every
    corner (outliers included); free: (P,) bool, the intrinsics fitted (not held);
    cov_formal: (P + 2, P + 2) covariance of intrinsics and warp from the Jacobian and the
    inliers' residual variance (0 in a held parameter's row and column); cov_leave_out: the same
    from the spread of the leave-views-out solves (``n_groups`` groups of views, each left out
    in turn and the rest re-solved from this solution, redoing what ``with_leave_out`` says; the
    grouped jackknife (G - 1) / G * sum of the outer products of their deviations from their
    mean; None with fewer than 3 views); sigma_px: the robust per-axis corner noise; rss and dof of the inliers.
    """

    theta: Array
    warp_m: Array
    rvecs: list[Array]
    tvecs: list[Array]
    inliers: list[BoolArray]
    residuals: list[Array]
    free: BoolArray
    cov_formal: Array
    cov_leave_out: Array | None
    n_groups: int
    fit_warp: bool
    sigma_px: float
    rss: float
    dof: int
    iterations: int


@dataclass(frozen=True, slots=True)
class _Blocks:
    U: Array  # (G, G) sum of A^T A
    ga: Array  # (G,)
    W: list[Array]  # (G, 6) A^T B per view
    V: list[Array]  # (6, 6) B^T B per view
    gb: list[Array]  # (6,) B^T r per view
    Sv: list[Array]  # (G, G) per view A^T A - W V^-1 W^T
    cost: float
    n_res: int


class _Problem:
    """The least-squares problem over one set of views (see the module docstring)."""

    def __init__(
        self,
        model: ModelName,
        obj: Sequence[Array],
        img: Sequence[Array],
        extent: tuple[float, float, float, float],
        free: BoolArray,
        fit_warp: bool,
    ) -> None:
        self.model = model
        self.obj = list(obj)
        self.img = list(img)
        self.basis = [warp_basis(o, extent) for o in obj]
        self.free = free
        self.fit_warp = fit_warp
        self.cols = np.concatenate([free, np.full(N_WARP, fit_warp)])

    def residuals(
        self, theta: Array, warp: Array, rvec: Array, tvec: Array, v: int
    ) -> tuple[Array, Array, Array]:
        """(N, 2) residuals of view v, and the Jacobians (2N, P + 2) global, (2N, 6) pose."""
        K, dist = _K_dist(theta)
        o = self.obj[v].copy()
        o[:, 2] += self.basis[v] @ warp
        px, J_int, J_ext = project_with_jacobian(self.model, o, rvec, tvec, K, dist)
        R = _rodrigues(rvec)
        # d px / d z of the board point = d px / d tvec @ R[:, 2] (p_cam = R p + t)
        dz = (J_ext[:, 3:6] @ R[:, 2]).reshape(-1, 2)  # (N, 2)
        J_w = (dz[:, :, None] * self.basis[v][:, None, :]).reshape(-1, N_WARP)
        return px - self.img[v], np.hstack([J_int, J_w]), J_ext

    def blocks(
        self,
        theta: Array,
        warp: Array,
        rvecs: Sequence[Array],
        tvecs: Sequence[Array],
        inliers: Sequence[BoolArray],
    ) -> _Blocks:
        cols = self.cols
        G = int(cols.sum())
        U = np.zeros((G, G))
        ga = np.zeros(G)
        W, V, gb, Sv = [], [], [], []
        cost = 0.0
        n_res = 0
        for v in range(len(self.obj)):
            r, A, B = self.residuals(theta, warp, rvecs[v], tvecs[v], v)
            keep = np.repeat(inliers[v], 2)
            rr = r.reshape(-1)[keep]
            A = A[keep][:, cols]
            B = B[keep]
            AtA, AtB, BtB = A.T @ A, A.T @ B, B.T @ B
            Atr, Btr = A.T @ rr, B.T @ rr
            Vi = np.linalg.inv(BtB + 1e-12 * np.eye(6))
            U += AtA
            ga += Atr
            W.append(AtB)
            V.append(BtB)
            gb.append(Btr)
            Sv.append(AtA - AtB @ Vi @ AtB.T)
            cost += float(rr @ rr)
            n_res += rr.size
        return _Blocks(U=U, ga=ga, W=W, V=V, gb=gb, Sv=Sv, cost=cost, n_res=n_res)

    def cost(
        self,
        theta: Array,
        warp: Array,
        rvecs: Sequence[Array],
        tvecs: Sequence[Array],
        inliers: Sequence[BoolArray],
    ) -> float:
        K, dist = _K_dist(theta)
        total = 0.0
        for v in range(len(self.obj)):
            o = self.obj[v].copy()
            o[:, 2] += self.basis[v] @ warp
            px = project_only(self.model, o, rvecs[v], tvecs[v], K, dist)
            e = (px - self.img[v])[inliers[v]]
            total += float(np.sum(e**2))
        return total if np.isfinite(total) else np.inf


def _rodrigues(rvec: Array) -> Array:
    import cv2

    return np.asarray(cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0], dtype=np.float64)


def _solve_scaled(S: Array, rhs: Array) -> Array:
    d = np.sqrt(np.clip(np.diag(S), 1e-300, None))
    y = np.linalg.solve(S / d[:, None] / d[None, :], rhs / d)
    return np.asarray(y / d)


def _lm(
    prob: _Problem,
    theta: Array,
    warp: Array,
    rvecs: list[Array],
    tvecs: list[Array],
    inliers: Sequence[BoolArray],
    max_iterations: int,
) -> tuple[Array, Array, list[Array], list[Array], int]:
    """Levenberg-Marquardt from the given start; returns the converged parameters and the
    number of iterations."""
    cols = prob.cols
    lam = 1e-6
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 - returned
        b = prob.blocks(theta, warp, rvecs, tvecs, inliers)
        improved = False
        rel = 0.0
        for _ in range(12):
            S = b.U * 1.0
            S[np.diag_indices_from(S)] *= 1.0 + lam
            rhs = -b.ga.copy()
            Vd = []
            for W, V, gb in zip(b.W, b.V, b.gb, strict=True):
                Vl = V.copy()
                Vl[np.diag_indices_from(Vl)] *= 1.0 + lam
                Vl += 1e-12 * np.eye(6)
                Vi = np.linalg.inv(Vl)
                Vd.append(Vi)
                S -= W @ Vi @ W.T
                rhs += W @ Vi @ gb
            try:
                da = _solve_scaled(S, rhs)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            dbs = [Vi @ (-gb - W.T @ da) for Vi, W, gb in zip(Vd, b.W, b.gb, strict=True)]
            step = np.zeros(cols.size)
            step[cols] = da
            t_new = theta + step[: theta.size]
            w_new = warp + step[theta.size :]
            r_new = [r + db[:3] for r, db in zip(rvecs, dbs, strict=True)]
            tv_new = [t + db[3:] for t, db in zip(tvecs, dbs, strict=True)]
            c_new = prob.cost(t_new, w_new, r_new, tv_new, inliers)
            if c_new < b.cost:
                rel = (b.cost - c_new) / max(b.cost, 1e-300)
                theta, warp, rvecs, tvecs = t_new, w_new, r_new, tv_new
                lam = max(lam / 10.0, 1e-12)
                improved = True
                break
            lam *= 10.0
        if not improved or rel < 1e-12:
            break
    return theta, warp, rvecs, tvecs, it


def _robust_sigma(residuals: Sequence[Array], inliers: Sequence[BoolArray]) -> float:
    r2 = np.concatenate(
        [np.sum(r[m] ** 2, axis=1) for r, m in zip(residuals, inliers, strict=True)]
    )
    return float(np.sqrt(np.median(r2) / (2.0 * np.log(2.0)))) if r2.size else 0.0


def _all_residuals(
    prob: _Problem, theta: Array, warp: Array, rvecs: Sequence[Array], tvecs: Sequence[Array]
) -> list[Array]:
    K, dist = _K_dist(theta)
    out = []
    for v in range(len(prob.obj)):
        o = prob.obj[v].copy()
        o[:, 2] += prob.basis[v] @ warp
        out.append(project_only(prob.model, o, rvecs[v], tvecs[v], K, dist) - prob.img[v])
    return out


def _inliers(residuals: Sequence[Array], sigma: float, k: float) -> list[BoolArray]:
    out = []
    for r in residuals:
        d = np.linalg.norm(r, axis=1)
        m = d <= k * sigma
        if m.sum() < MIN_VIEW_CORNERS:
            m = np.zeros(len(d), dtype=bool)
            m[np.argsort(d)[:MIN_VIEW_CORNERS]] = True
        out.append(m)
    return out


def groups_of(n_views: int) -> list[NDArray[np.int64]]:
    """The views of each group left out in turn: ``min(n_views, MAX_GROUPS)`` interleaved groups
    (view v in group v mod G), so each group spans the capture."""
    G = min(n_views, MAX_GROUPS)
    return [np.arange(g, n_views, G) for g in range(G)]


def refine(
    model: ModelName,
    obj: Sequence[Array],
    img: Sequence[Array],
    extent: tuple[float, float, float, float],
    K: Array,
    dist: Array,
    rvecs: Sequence[Array],
    tvecs: Sequence[Array],
    *,
    fixed: Sequence[str] = (),
    param_names: Sequence[str],
    fit_warp: bool = True,
    outlier_k: float = 4.0,
    max_rounds: int = 5,
    max_iterations: int = 50,
    leave_out: bool = True,
    inliers0: Sequence[BoolArray] | None = None,
) -> Refined:
    """Refine OpenCV's solve (K (3, 3), dist, per-view rvecs / tvecs (3,)) of views with board
    points obj[i] (N_i, 3) and corners img[i] (N_i, 2); ``inliers0``: the corners' inlier flags
    to start the rejection from (every corner in by default; the rejection is redone either
    way, a corner left out coming back in when its residual allows)."""
    free = np.array([n not in fixed for n in param_names])
    prob = _Problem(model, obj, img, extent, free, fit_warp)
    theta = intrinsics_vector(K, dist)
    warp = np.zeros(N_WARP)
    rv = [np.asarray(r, dtype=np.float64).copy() for r in rvecs]
    tv = [np.asarray(t, dtype=np.float64).copy() for t in tvecs]
    inliers: list[BoolArray] = (
        [np.ones(len(o), dtype=bool) for o in obj]
        if inliers0 is None
        else [np.asarray(m, dtype=bool).copy() for m in inliers0]
    )
    total_it = 0
    for _ in range(max_rounds):
        theta, warp, rv, tv, it = _lm(prob, theta, warp, rv, tv, inliers, max_iterations)
        total_it += it
        res = _all_residuals(prob, theta, warp, rv, tv)
        sigma = _robust_sigma(res, inliers)
        new = _inliers(res, sigma, outlier_k) if outlier_k > 0 else inliers
        if all(np.array_equal(a, b) for a, b in zip(new, inliers, strict=True)):
            break
        inliers = new
    res = _all_residuals(prob, theta, warp, rv, tv)
    sigma = _robust_sigma(res, inliers)
    b = prob.blocks(theta, warp, rv, tv, inliers)
    cols = prob.cols
    G = int(cols.sum())
    S = sum(b.Sv, np.zeros((G, G)))
    n_par = G + 6 * len(obj)
    dof = max(b.n_res - n_par, 1)
    s2 = b.cost / dof
    P = theta.size + N_WARP
    cov = np.zeros((P, P))
    try:
        cov[np.ix_(cols, cols)] = _inv_scaled(S) * s2
    except np.linalg.LinAlgError:
        cov = np.full((P, P), np.inf)
    out = Refined(
        theta=theta,
        warp_m=warp,
        rvecs=rv,
        tvecs=tv,
        inliers=inliers,
        residuals=res,
        free=free,
        cov_formal=cov,
        cov_leave_out=None,
        n_groups=0,
        fit_warp=fit_warp,
        sigma_px=sigma,
        rss=b.cost,
        dof=dof,
        iterations=total_it,
    )
    return with_leave_out(model, obj, img, extent, out, max_iterations) if leave_out else out


@dataclass(frozen=True, slots=True, kw_only=True)
class Decisions:
    """What a solve decides from its data, redone on every leave-out subset.

    ``param_names``, ``fixed``: the intrinsics and those held; ``outlier_k``: the per-corner
    rejection (0: none); ``fit_board_warp``: the warp is tried, and kept only when its Wald test
    (``warp_p_value``) rejects a flat board at ``warp_alpha``.
    """

    param_names: tuple[str, ...]
    fixed: tuple[str, ...] = ()
    outlier_k: float = 4.0
    fit_board_warp: bool = True
    warp_alpha: float = 1e-3


def warp_p_value(ref: Refined) -> float:
    """p-value of the Wald test of ``ref``'s fitted warp (its formal covariance, chi-square with
    2 degrees of freedom) against a flat board; 1 when the warp was not fitted."""
    from scipy.stats import chi2

    if not ref.fit_warp:
        return 1.0
    P = ref.theta.size
    w = ref.warp_m
    try:
        stat = float(w @ np.linalg.solve(ref.cov_formal[P:, P:], w))
    except np.linalg.LinAlgError:
        stat = 0.0
    return float(chi2.sf(stat, 2)) if np.isfinite(stat) else 1.0


def refine_decided(
    model: ModelName,
    obj: Sequence[Array],
    img: Sequence[Array],
    extent: tuple[float, float, float, float],
    K: Array,
    dist: Array,
    rvecs: Sequence[Array],
    tvecs: Sequence[Array],
    decisions: Decisions,
    max_iterations: int = 50,
    inliers0: Sequence[BoolArray] | None = None,
) -> tuple[Refined, Refined | None]:
    """``refine`` with the per-corner rejection and the warp decision of ``decisions`` (no
    leave-out): the solve kept, and the one with the warp fitted (None when not tried). The
    flat re-solve after a rejected warp starts where the warped one did (started from the warped
    solution, the corner rejection can stop elsewhere: the OpenCV tutorial's fx moved 3 %)."""

    def run(
        warp: bool,
        K: Array,
        dist: Array,
        rv: Sequence[Array],
        tv: Sequence[Array],
        inl: Sequence[BoolArray] | None,
    ) -> Refined:
        return refine(
            model,
            obj,
            img,
            extent,
            K,
            dist,
            rv,
            tv,
            fixed=decisions.fixed,
            param_names=decisions.param_names,
            fit_warp=warp,
            outlier_k=decisions.outlier_k,
            max_iterations=max_iterations,
            leave_out=False,
            inliers0=inl,
        )

    if not decisions.fit_board_warp:
        return run(False, K, dist, rvecs, tvecs, inliers0), None
    warped = run(True, K, dist, rvecs, tvecs, inliers0)
    if warp_p_value(warped) < decisions.warp_alpha:
        return warped, warped
    return run(False, K, dist, rvecs, tvecs, inliers0), warped


def with_leave_out(
    model: ModelName,
    obj: Sequence[Array],
    img: Sequence[Array],
    extent: tuple[float, float, float, float],
    ref: Refined,
    max_iterations: int = 50,
    decisions: Decisions | None = None,
) -> Refined:
    """``ref`` with its leave-views-out covariance (unchanged with fewer than 3 views).

    With ``decisions``, each leave-out solve redoes what the whole solve decided from the data:
    the per-corner rejection (from every corner in, as the whole solve starts: started from
    ``ref``'s flags instead, it stops at their fixed point and the right camera of the ROS
    fisheye stereo set reads cy 0.53 of its from-scratch spread) and the warp test, warm-started
    from ``ref``, so the spread includes their variability; without, it keeps ``ref``'s inlier
    flags and warp choice. A subset that keeps a warp the whole solve did not contributes only its intrinsics;
    one that drops a warp the whole solve kept contributes a warp of 0.
    """
    groups = groups_of(len(obj))
    if len(groups) < 3:
        return ref
    prob_cols = np.concatenate([ref.free, np.full(N_WARP, ref.fit_warp)])
    K0, d0 = _K_dist(ref.theta)
    deltas = []
    for g in groups:
        rest = np.setdiff1d(np.arange(len(obj)), g)
        o_g, i_g = [obj[v] for v in rest], [img[v] for v in rest]
        rv_g, tv_g = [ref.rvecs[v] for v in rest], [ref.tvecs[v] for v in rest]
        if decisions is not None:
            r_g, _ = refine_decided(
                model,
                o_g,
                i_g,
                extent,
                K0,
                d0,
                rv_g,
                tv_g,
                decisions,
                max_iterations,
            )
            t_g, w_g = r_g.theta, r_g.warp_m
        else:
            sub = _Problem(model, o_g, i_g, extent, ref.free, ref.fit_warp)
            t_g, w_g, _, _, _ = _lm(
                sub,
                ref.theta,
                ref.warp_m,
                rv_g,
                tv_g,
                [ref.inliers[v] for v in rest],
                max_iterations,
            )
        deltas.append(np.concatenate([t_g, w_g])[prob_cols])
    D = np.array(deltas)
    D -= D.mean(axis=0)
    n_g = len(groups)
    P = ref.theta.size + N_WARP
    cov_lo = np.zeros((P, P))
    cov_lo[np.ix_(prob_cols, prob_cols)] = (n_g - 1) / n_g * (D.T @ D)
    return replace(ref, cov_leave_out=cov_lo, n_groups=n_g)


def _inv_scaled(S: Array) -> Array:
    d = np.sqrt(np.clip(np.diag(S), 1e-300, None))
    return np.asarray(np.linalg.inv(S / d[:, None] / d[None, :]) / d[:, None] / d[None, :])


#: the leave-views-out variance replaces the formal one when their ratio exceeds this quantile of
#: its own scatter (chi-square with G - 1 degrees of freedom over G - 1) for independent errors
LEAVE_OUT_QUANTILE = 0.95


def combined_covariance(cov_formal: Array, cov_leave_out: Array | None, n_groups: int) -> Array:
    """The reported covariance: the formal one, with each parameter's sigma raised to its
    leave-views-out sigma where that is larger by more than the leave-out estimate's own
    scatter explains (``LEAVE_OUT_QUANTILE``); the correlations stay the formal ones.

    The formal covariance knows only the corners' scatter; the views' spread also holds what is
    common to a view's corners (a board pose the model cannot reach, a bent or mis-measured
    board, a lens the model does not fit), which the residuals alone cannot show. With
    independent corner errors only, the leave-out variance scatters about the formal one (as
    chi-square / (G - 1) for G groups): taking the larger of the two every time would overstate
    the uncertainty there (measured: 20-35 % on rendered captures), hence the test.
    """
    if cov_leave_out is None or n_groups < 3 or not np.all(np.isfinite(cov_formal)):
        return cov_formal
    from scipy.stats import chi2

    limit = float(chi2.ppf(LEAVE_OUT_QUANTILE, n_groups - 1)) / (n_groups - 1)
    vf = np.clip(np.diag(cov_formal), 0.0, None)
    vl = np.clip(np.diag(cov_leave_out), 0.0, None)
    ratio = np.where(vf > 0, vl / np.where(vf > 0, vf, 1.0), 1.0)
    scale = np.where(ratio > limit, np.sqrt(ratio), 1.0)
    return np.asarray(cov_formal * scale[:, None] * scale[None, :])
