"""One nonlinear least-squares refinement of board-corner reprojection error over rig poses.

Every observation is one camera's view of the board at one robot pose, through the chain

    T_camera_board = inv(T_cparent_camera) @ L(T_base_ee) @ T_bparent_board

where ``T_cparent_camera`` (the camera in its parent, ``base`` or ``ee``) and
``T_bparent_board`` (the board in its parent) are unknowns and ``L`` is the known link between
the two parents at that pose: identity, ``T_base_ee`` (camera on base, board on ee) or its
inverse (camera on ee, board on base). Hand-eye (one camera) and the rig solve (many cameras)
are the same problem.

Robot poses are not exact: with ``robot_sigma`` each pose gets its own small correction
``[R Exp(dr) | t + dt]`` with a Gaussian prior (dt / sigma_t, dr / sigma_r), an errors-in-variables
model. Without it the poses count as exact, which understates the uncertainty as soon as the
robot's own error moves the board by more than the corner noise (0.1 mm / 0.01 deg at 0.6 m is
about 0.15 px, correlated over every corner of the view).

Pixel residuals are whitened by the corner noise sigma_px, estimated from the residuals of a
first solve and then fixed for a second one; a robust loss (``soft_l1`` by default, scale 3
sigma) keeps a bad corner from pulling the result. Unknown poses are parametrised as right
perturbations ``[R0 Exp(dr) | t0 + dt]`` so the (6, 6) covariance blocks are directly the
translation (metres, parent frame) and rotation (radians, the pose's own axes) uncertainty:
(J^T W J)^-1 at the solution.

The Jacobian is analytic (``view_residual_jacobians``: the lens's d pixel / d point from
OpenCV's projection, chained through the pose perturbations; the robot-pose block feeds the
whitening). The unknowns are only the free cameras and the board (6 each; robot poses are
marginalised, not parameters), so each view's rows touch one camera block and the board block
and J is tall and thin; the trust-region steps use ``lsmr`` rather than an SVD of all of J.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from service.vision.camera import CameraModel

Array = NDArray[np.float64]
Link = Literal["same", "base_ee", "ee_base"]
Loss = Literal["linear", "soft_l1", "huber", "cauchy"]
_TR_SOLVER = "lsmr"


@dataclass(frozen=True, slots=True, kw_only=True)
class ChainObservation:
    """One view: camera index, robot pose index and the link between the two parents.

    obj: (N, 3) board-frame corners; px: (N, 2) detected pixels.
    """

    camera: int
    pose: int
    link: Link
    obj: Array = field(repr=False)
    px: Array = field(repr=False)


@dataclass(frozen=True, slots=True, kw_only=True)
class BundleResult:
    """Refined poses with (6, 6) covariances of (dt [m], dr [rad]) for each unknown.

    T_base_ee: the robot poses used; residuals_px per observation (N_i, 2) projected -
    detected; sigma_px: the corner noise per axis the fit implies.
    """

    T_cparent_camera: tuple[Array, ...] = field(repr=False)
    T_bparent_board: Array = field(repr=False)
    T_base_ee: tuple[Array, ...] = field(repr=False)
    cov_camera: tuple[Array, ...] = field(repr=False)
    cov_board: Array = field(repr=False)
    residuals_px: tuple[Array, ...] = field(repr=False)
    rms_px: float
    sigma_px: float
    n_evaluations: int


def _exp(r: Array) -> Array:
    """Rotation vector -> (3, 3) (cv2.Rodrigues: ~10x cheaper than scipy here, hot loop)."""
    R, _ = cv2.Rodrigues(np.asarray(r, dtype=np.float64).reshape(3, 1))
    return np.asarray(R, dtype=np.float64)


def _inv(T: Array) -> Array:
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def _perturb(T0: Array, d: Array) -> Array:
    T = T0.copy()
    T[:3, :3] = T0[:3, :3] @ _exp(d[3:6])
    T[:3, 3] = T0[:3, 3] + d[:3]
    return T


def _link(link: Link, T_base_ee: Array) -> Array:
    if link == "same":
        return np.eye(4)
    if link == "base_ee":
        return T_base_ee
    return _inv(T_base_ee)


def _skew(v: Array) -> Array:
    """(N, 3) -> (N, 3, 3) cross-product matrices [v]_x."""
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def _right_jacobian(r: Array) -> Array:
    """(3, 3) J_r of SO(3): Exp(r + d) = Exp(r) Exp(J_r(r) d) to first order."""
    th = float(np.linalg.norm(r))
    S = _skew(r)[0]
    if th < 1e-8:
        return np.asarray(np.eye(3) - 0.5 * S, dtype=np.float64)
    a = (1 - np.cos(th)) / th**2
    b = (th - np.sin(th)) / th**3
    return np.asarray(np.eye(3) - a * S + b * (S @ S), dtype=np.float64)


def _project_with_point_jacobian(camera: CameraModel, p_cam: Array) -> tuple[Array, Array]:
    """(N, 2) pixels and (N, 2, 3) d pixel / d p_cam; points behind the camera give NaN, 0."""
    n = p_cam.shape[0]
    px = np.full((n, 2), np.nan)
    J = np.zeros((n, 2, 3))
    front = p_cam[:, 2] > 1e-9
    if not np.any(front):
        return px, J
    obj = p_cam[front].reshape(-1, 1, 3)
    zero = np.zeros(3)
    if camera.model == "fisheye":
        q, Jc = cv2.fisheye.projectPoints(obj, zero, zero, camera.K, camera.dist.reshape(1, 4))
        # columns: f(2), c(2), k(4), rvec(3), tvec(3), alpha; d/d tvec at zero pose = d/d p_cam
        Jt = np.asarray(Jc, dtype=np.float64)[:, 11:14]
    else:
        q, Jc = cv2.projectPoints(obj, zero, zero, camera.K, camera.dist)
        Jt = np.asarray(Jc, dtype=np.float64)[:, 3:6]  # rvec(3), tvec(3), f, c, dist
    px[front] = np.asarray(q, dtype=np.float64).reshape(-1, 2)
    J[front] = Jt.reshape(-1, 2, 3)
    return px, J


def view_residual_jacobians(
    camera: CameraModel,
    T_cparent_camera: Array,
    T_base_ee: Array,
    link: Link,
    T_bparent_board: Array,
    obs: ChainObservation,
    *,
    robot: bool = True,
) -> tuple[Array, Array, Array, Array]:
    """Residuals (2N,) projected - detected and their analytic Jacobians (2N, 6) with respect to
    right perturbations (dt, dr) of the camera pose, the board pose and the robot pose.

    Rows are (u0, v0, u1, v1, ...), as ``view_residual(...).reshape(-1)``. ``robot=False``
    skips the robot-pose block (returned as zeros).
    """
    Rc, tc = T_cparent_camera[:3, :3], T_cparent_camera[:3, 3]
    Rb, tb = T_bparent_board[:3, :3], T_bparent_board[:3, 3]
    q_b = obs.obj @ Rb.T + tb  # corners in the board's parent
    L = _link(link, T_base_ee)
    q_c = q_b @ L[:3, :3].T + L[:3, 3]  # in the camera's parent
    p = (q_c - tc) @ Rc  # Rc^T (q_c - tc), camera frame
    px, Jp = _project_with_point_jacobian(camera, p)
    r = px - obs.px
    bad = ~np.all(np.isfinite(r), axis=1)
    r[bad] = 1e3
    Jp[bad] = 0.0
    n = p.shape[0]
    RcT = Rc.T
    J2 = Jp.reshape(2 * n, 3)  # rows d pixel-coordinate / d p_cam

    def rep(v: Array) -> Array:
        return np.repeat(v, 2, axis=0)  # one point per pixel-coordinate row

    # A row j times [v]_x is j x v: the rotation columns are cross products, no (n, 3, 3) stacks.
    # camera: p = Exp(-dr) Rc^T (q_c - tc - dt)
    J_cam = np.empty((2 * n, 6))
    J_cam[:, :3] = J2 @ -RcT
    J_cam[:, 3:] = np.cross(J2, rep(p))
    # board: q_b = Rb Exp(dr) obj + tb + dt
    M = RcT @ L[:3, :3]
    J_board = np.empty((2 * n, 6))
    J_board[:, :3] = J2 @ M
    J_board[:, 3:] = -np.cross(J2 @ (M @ Rb), rep(obs.obj))
    # robot pose P = [R Exp(dr) | t + dt]: L = P (base_ee) or inv(P) (ee_base)
    J_robot = np.zeros((2 * n, 6))
    if robot and link == "base_ee":
        RP = T_base_ee[:3, :3]
        J_robot[:, :3] = J2 @ RcT
        J_robot[:, 3:] = -np.cross(J2 @ (RcT @ RP), rep(q_b))
    elif robot and link == "ee_base":
        RP = T_base_ee[:3, :3]
        J_robot[:, :3] = J2 @ (-RcT @ RP.T)
        J_robot[:, 3:] = np.cross(J2 @ RcT, rep(q_c))
    return r.reshape(-1), J_cam, J_board, J_robot


def view_residual(
    camera: CameraModel,
    T_cparent_camera: Array,
    T_link: Array,
    T_bparent_board: Array,
    obs: ChainObservation,
) -> Array:
    """(N, 2) projected - detected for one view."""
    T_cb = _inv(T_cparent_camera) @ T_link @ T_bparent_board
    p_cam = obs.obj @ T_cb[:3, :3].T + T_cb[:3, 3]
    r = camera.project(p_cam) - obs.px
    # A corner pushed behind the camera gets a large finite residual so the solver backs off.
    r[~np.isfinite(r)] = 1e3
    return r


def chain_residuals(
    cameras: Sequence[CameraModel],
    T_cparent_camera: Sequence[Array],
    T_bparent_board: Array,
    T_base_ee: Sequence[Array],
    observations: Sequence[ChainObservation],
) -> list[Array]:
    """(N_i, 2) projected - detected for every observation, through the chain."""
    return [
        view_residual(
            cameras[o.camera],
            T_cparent_camera[o.camera],
            _link(o.link, T_base_ee[o.pose]),
            T_bparent_board,
            o,
        )
        for o in observations
    ]


def rms_px(res: Sequence[Array]) -> float:
    """sqrt(mean |r|^2) over every corner of ``res`` (a 2-D error, like OpenCV's rms)."""
    allr = np.concatenate([r.reshape(-1, 2) for r in res])
    return float(np.sqrt(np.mean(np.sum(allr**2, axis=1))))


class _Problem:
    """Parameters: [free cameras 6 each][board 6 unless fixed].

    With robot_sigma, each view's residuals are whitened by their covariance
    sigma_px^2 I + J_pose S_robot J_pose^T: the robot pose errors marginalised to first order
    (the same estimate as carrying a corrected pose per view with its prior, without the
    6 parameters per pose).
    """

    def __init__(
        self,
        cameras: Sequence[CameraModel],
        cams0: list[Array],
        board0: Array,
        poses: list[Array],
        observations: Sequence[ChainObservation],
        free_cams: list[int],
        fix_board: bool,
        robot_sigma: tuple[float, float] | None,
    ) -> None:
        self.cameras = cameras
        self.cams0, self.board0, self.poses = cams0, board0, poses
        self.obs = observations
        self.free_cams = free_cams
        self.fix_board = fix_board
        self.robot_sigma = robot_sigma
        self.n = 6 * len(free_cams) + (0 if fix_board else 6)
        self.n_px = [2 * o.obj.shape[0] for o in observations]
        self.m_px = sum(self.n_px)
        self.sigma_px = 1.0
        self.whiten: list[Array | None] = [None] * len(observations)

    def unpack(self, x: Array) -> tuple[list[Array], Array]:
        cams = list(self.cams0)
        for k, c in enumerate(self.free_cams):
            cams[c] = _perturb(self.cams0[c], x[6 * k : 6 * k + 6])
        board = self.board0
        if not self.fix_board:
            o = 6 * len(self.free_cams)
            board = _perturb(self.board0, x[o : o + 6])
        return cams, board

    def pixel_residuals(self, x: Array) -> list[Array]:
        cams, board = self.unpack(x)
        return chain_residuals(self.cameras, cams, board, self.poses, self.obs)

    def update_whitening(self, x: Array) -> None:
        """Per-view inverse square roots of the residual covariance at ``x``."""
        cams, board = self.unpack(x)
        for i, o in enumerate(self.obs):
            n = self.n_px[i]
            S = np.eye(n) * self.sigma_px**2
            if self.robot_sigma is not None and o.link != "same":
                st, sr = self.robot_sigma
                _, _, _, Jp = view_residual_jacobians(
                    self.cameras[o.camera], cams[o.camera], self.poses[o.pose], o.link, board, o
                )
                S = S + (Jp * np.array([st**2] * 3 + [sr**2] * 3)) @ Jp.T
            L = np.linalg.cholesky(S)
            self.whiten[i] = np.linalg.inv(L)

    def fun(self, x: Array) -> Array:
        res = self.pixel_residuals(x)
        out = []
        for W, r in zip(self.whiten, res, strict=True):
            v = r.reshape(-1)
            out.append(v / self.sigma_px if W is None else W @ v)
        return np.concatenate(out)

    def jac(self, x: Array) -> Array:
        """Analytic (m, n) Jacobian of ``fun`` at ``x``: each view's rows touch its own camera's
        block and the board's; rotation columns carry the right Jacobian of the current
        perturbation (Exp(r + d) = Exp(r) Exp(J_r d))."""
        cams, board = self.unpack(x)
        col = {c: 6 * k for k, c in enumerate(self.free_cams)}
        ob = 6 * len(self.free_cams)
        Jr_cam = {c: _right_jacobian(x[col[c] + 3 : col[c] + 6]) for c in self.free_cams}
        Jr_board = None if self.fix_board else _right_jacobian(x[ob + 3 : ob + 6])
        J = np.zeros((self.m_px, self.n))
        row = 0
        for i, o in enumerate(self.obs):
            n = self.n_px[i]
            _, Jc, Jb, _ = view_residual_jacobians(
                self.cameras[o.camera],
                cams[o.camera],
                self.poses[o.pose],
                o.link,
                board,
                o,
                robot=False,
            )
            block = np.zeros((n, self.n))
            if o.camera in col:
                k = col[o.camera]
                block[:, k : k + 3] = Jc[:, :3]
                block[:, k + 3 : k + 6] = Jc[:, 3:] @ Jr_cam[o.camera]
            if Jr_board is not None:
                block[:, ob : ob + 3] = Jb[:, :3]
                block[:, ob + 3 : ob + 6] = Jb[:, 3:] @ Jr_board
            W = self.whiten[i]
            J[row : row + n] = block / self.sigma_px if W is None else W @ block
            row += n
        return J


def refine_chain(
    cameras: Sequence[CameraModel],
    T_cparent_camera0: Sequence[Array],
    T_bparent_board0: Array,
    T_base_ee: Sequence[Array],
    observations: Sequence[ChainObservation],
    *,
    robot_sigma: tuple[float, float] | None = None,
    fixed_cameras: Sequence[bool] | None = None,
    fix_board: bool = False,
    loss: Loss = "soft_l1",
    f_scale_sigma: float = 3.0,
    sigma_px0: float = 0.3,
) -> BundleResult:
    """Refine every free camera pose and the board pose by robust reprojection least squares.

    ``robot_sigma``: (metres, radians) 1-sigma per axis of each robot pose, or None for exact.
    ``f_scale_sigma``: residuals above this many sigma are down-weighted by the robust loss.
    """
    n_cam = len(T_cparent_camera0)
    fixed = list(fixed_cameras) if fixed_cameras is not None else [False] * n_cam
    free_cams = [c for c in range(n_cam) if not fixed[c]]
    if robot_sigma is not None and (robot_sigma[0] <= 0 or robot_sigma[1] <= 0):
        raise ValueError("robot_sigma must be positive (or None for exact robot poses)")
    prob = _Problem(
        cameras,
        [np.asarray(T, dtype=np.float64) for T in T_cparent_camera0],
        np.asarray(T_bparent_board0, dtype=np.float64),
        [np.asarray(T, dtype=np.float64) for T in T_base_ee],
        observations,
        free_cams,
        fix_board,
        robot_sigma,
    )
    if prob.n == 0:
        raise ValueError("nothing to refine: every pose is fixed")
    if prob.m_px <= prob.n:
        raise ValueError(f"{prob.m_px // 2} corners cannot determine {prob.n} parameters")
    prob.sigma_px = sigma_px0
    nfev = 0
    x = np.zeros(prob.n)
    for _ in range(2):
        prob.update_whitening(x)
        sol = least_squares(
            prob.fun,
            x,
            jac=prob.jac,
            method="trf",
            loss=loss,
            f_scale=f_scale_sigma,
            x_scale="jac",
            xtol=1e-10,
            ftol=1e-10,
            gtol=1e-10,
            max_nfev=100,
            tr_solver=_TR_SOLVER,
        )
        x = sol.x
        nfev += int(sol.nfev)
        r = np.concatenate([e.reshape(-1) for e in prob.pixel_residuals(x)])
        if robot_sigma is None:
            # Per-axis corner noise: the residuals over their degrees of freedom.
            prob.sigma_px = max(float(np.sqrt(r @ r / max(prob.m_px - prob.n, 1))), 1e-4)
        else:
            # The pixel share of the whitened chi^2: scale sigma_px so chi^2 / dof = 1
            # (approximately, holding the robot's share fixed).
            chi2 = float(np.sum(prob.fun(x) ** 2)) / max(prob.m_px - prob.n, 1)
            prob.sigma_px = max(prob.sigma_px * float(np.sqrt(chi2)), 1e-4)
    cams1, board1 = prob.unpack(x)
    # Re-linearise at the solution (perturbations zero) for the covariance.
    prob.cams0, prob.board0 = cams1, board1
    x0 = np.zeros(prob.n)
    prob.update_whitening(x0)
    J = prob.jac(x0)
    w = robust_weights(prob.fun(x0), loss, f_scale_sigma)
    Jw = J * w[:, None]
    cov: Array
    try:
        cov = np.asarray(np.linalg.inv(Jw.T @ Jw), dtype=np.float64)
    except np.linalg.LinAlgError:
        cov = np.full((prob.n, prob.n), np.inf)
    cov_cams: list[Array] = [np.zeros((6, 6)) for _ in range(n_cam)]
    for k, c in enumerate(free_cams):
        cov_cams[c] = cov[6 * k : 6 * k + 6, 6 * k : 6 * k + 6]
    o = 6 * len(free_cams)
    cov_board = np.zeros((6, 6)) if fix_board else cov[o : o + 6, o : o + 6]
    res = chain_residuals(cameras, cams1, board1, prob.poses, observations)
    return BundleResult(
        T_cparent_camera=tuple(cams1),
        T_bparent_board=board1,
        T_base_ee=tuple(prob.poses),
        cov_camera=tuple(cov_cams),
        cov_board=cov_board,
        residuals_px=tuple(res),
        rms_px=rms_px(res),
        sigma_px=prob.sigma_px,
        n_evaluations=nfev,
    )


def robust_weights(r: Array, loss: str, f_scale: float) -> Array:
    """sqrt(rho'(z)) per residual: how much the robust loss lets each residual count."""
    z = (r / f_scale) ** 2
    if loss == "soft_l1":
        return np.asarray((1 + z) ** -0.25, dtype=np.float64)
    if loss == "huber":
        return np.asarray(np.where(z <= 1, 1.0, z**-0.25), dtype=np.float64)
    if loss == "cauchy":
        return np.asarray((1 + z) ** -0.5, dtype=np.float64)
    return np.ones_like(r)


def sigma_mm_deg(cov6: Array) -> tuple[Array, Array]:
    """Per-axis 1-sigma of a (6, 6) (dt, dr) covariance: translation (3,) mm, rotation (3,) deg."""
    d = np.sqrt(np.clip(np.diag(cov6), 0.0, None))
    return d[:3] * 1000.0, np.degrees(d[3:])
