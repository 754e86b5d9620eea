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

    def update_whitening(self, x: Array, step: float = 1e-7) -> None:
        """Per-view inverse square roots of the residual covariance at ``x``."""
        cams, board = self.unpack(x)
        for i, o in enumerate(self.obs):
            n = self.n_px[i]
            S = np.eye(n) * self.sigma_px**2
            if self.robot_sigma is not None and o.link != "same":
                st, sr = self.robot_sigma
                Jp = np.empty((n, 6))
                for k in range(6):
                    d = np.zeros(6)
                    d[k] = step
                    rp = view_residual(
                        self.cameras[o.camera],
                        cams[o.camera],
                        _link(o.link, _perturb(self.poses[o.pose], d)),
                        board,
                        o,
                    )
                    rm = view_residual(
                        self.cameras[o.camera],
                        cams[o.camera],
                        _link(o.link, _perturb(self.poses[o.pose], -d)),
                        board,
                        o,
                    )
                    Jp[:, k] = (rp - rm).reshape(-1) / (2 * step)
                S_robot = np.diag([st**2] * 3 + [sr**2] * 3)
                S = S + Jp @ S_robot @ Jp.T
            L = np.linalg.cholesky(S)
            self.whiten[i] = np.linalg.inv(L)

    def fun(self, x: Array) -> Array:
        res = self.pixel_residuals(x)
        out = []
        for W, r in zip(self.whiten, res, strict=True):
            v = r.reshape(-1)
            out.append(v / self.sigma_px if W is None else W @ v)
        return np.concatenate(out)

    def jac(self, x: Array, step: float = 1e-7) -> Array:
        """Central differences over the (few) pose parameters."""
        J = np.empty((self.m_px, self.n))
        for j in range(self.n):
            e = np.zeros(self.n)
            e[j] = step
            J[:, j] = (self.fun(x + e) - self.fun(x - e)) / (2 * step)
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
    w = _robust_weights(prob.fun(x0), loss, f_scale_sigma)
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


def _robust_weights(r: Array, loss: str, f_scale: float) -> Array:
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
