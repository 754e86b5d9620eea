"""Hand-eye calibration: OpenCV's closed-form methods as initial values, then one refinement.

Setups (API.md):

- ``eye-in-hand``: camera on the end effector, board fixed; X = ``T_ee_camera`` and the board
  pose Z = ``T_base_board``.
- ``eye-to-hand``: camera fixed, board on the end effector; X = ``T_base_camera`` and
  Z = ``T_ee_board``.
- ``robot-world``: the eye-in-hand rig solved as robot-world-hand-eye (both X and Z are the
  result; Shah and Li estimate both at once, the others get Z by averaging).

Each view i gives ``T_camera_board_i = inv(X) @ M_i @ Z`` with M_i = inv(T_base_ee_i)
(eye-in-hand) or T_base_ee_i (eye-to-hand). Every closed-form method of OpenCV gives an initial
(X, Z); ``auto`` keeps the one whose chain reprojects the corners best, and the refinement of
``service.calibration.bundle`` minimises the corners' reprojection error over X and Z with a
robust loss. Its 1-sigma in mm and degrees (``handeye_uncertainty``) combines the corner noise
the residuals imply, the robot's FK accuracy and a leave-k-out spread over the poses, and keeps
the three apart in the result.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from service.calibration.bundle import (
    ChainObservation,
    Link,
    Loss,
    chain_residuals,
    refine_chain,
)
from service.calibration.handeye_uncertainty import (
    LeaveKOut,
    PoseUncertainty,
    chain_linearisation,
    combine_X_Z,
    default_k,
    jackknife,
    pose_warnings,
)
from service.errors import BadInput
from service.geometry import (
    GeometryError,
    average_rotations,
    invert,
    make_T,
    validate_T,
)
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, board_pose
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]
Setup = Literal["eye-in-hand", "eye-to-hand", "robot-world"]
SETUPS: tuple[Setup, ...] = ("eye-in-hand", "eye-to-hand", "robot-world")


def unknown_names(setup: Setup) -> tuple[str, str]:
    """The names of the two unknowns (X, Z) a ``setup`` solves for."""
    if setup == "eye-to-hand":
        return "T_base_camera", "T_ee_board"
    return "T_ee_camera", "T_base_board"


HAND_EYE_METHODS: dict[str, int] = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS: dict[str, int] = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
METHODS: tuple[str, ...] = (*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS)

#: Relative rotations smaller than this carry no hand-eye information.
MIN_MOTION_RAD = np.radians(0.5)
#: Rotation axes closer than this to one common axis count as parallel.
PARALLEL_AXES_RAD = np.radians(2.0)
MIN_POSES = 3


class DegenerateHandEye(BadInput):
    """Poses that cannot determine the hand-eye transform (too few, or rotations about one axis)."""

    code = "degenerate_hand_eye"


@dataclass(frozen=True, slots=True, kw_only=True)
class InitialSolution:
    """One closed-form method's (X, Z) and the rms of its chain over the corners (px)."""

    method: str
    X: Array = field(repr=False)
    Z: Array = field(repr=False)
    rms_px: float


class HandEyeUnknowns:
    """The names of a hand-eye result's two unknowns and the warnings of their uncertainties,
    shared by the corner-based and the pose-based results (``_samples`` names what each
    uncertainty's samples are)."""

    __slots__ = ()
    _samples: ClassVar[str]
    setup: Setup
    uncertainty_X: PoseUncertainty | None
    uncertainty_Z: PoseUncertainty | None

    @property
    def x_name(self) -> str:
        return unknown_names(self.setup)[0]

    @property
    def z_name(self) -> str:
        return unknown_names(self.setup)[1]

    @property
    def warnings(self) -> list[str]:
        """What the uncertainty components say a user should know (empty when nothing)."""
        named = ((self.x_name, self.uncertainty_X), (self.z_name, self.uncertainty_Z))
        return pose_warnings(named, self._samples)


@dataclass(frozen=True, slots=True, kw_only=True)
class HandEyeResult(HandEyeUnknowns):
    """Hand-eye result. X, Z as in the module docstring; sigmas are 1-sigma per axis.

    sigma_X_t_mm (3,) in the parent frame, sigma_X_r_deg (3,) about X's own axes; likewise Z:
    the totals of ``uncertainty_X`` / ``uncertainty_Z`` (their components: formal, FK,
    leave-k-out; None when not refined). per_view_rms_px (M,); residuals_px per view (N_i, 2).
    """

    _samples: ClassVar[str] = "poses"

    setup: Setup
    method: str
    X: Array = field(repr=False)
    Z: Array = field(repr=False)
    rms_px: float
    sigma_X_t_mm: Array = field(repr=False)
    sigma_X_r_deg: Array = field(repr=False)
    sigma_Z_t_mm: Array = field(repr=False)
    sigma_Z_r_deg: Array = field(repr=False)
    per_view_rms_px: Array = field(repr=False)
    residuals_px: tuple[Array, ...] = field(repr=False)
    initial: tuple[InitialSolution, ...]
    refined: bool
    uncertainty_X: PoseUncertainty | None = None
    uncertainty_Z: PoseUncertainty | None = None
    leave_k_out: LeaveKOut | None = None
    sigma_px: float | None = None
    robot_sigma_mm: float | None = None
    robot_sigma_deg: float | None = None

    @property
    def sigma_translation_mm(self) -> float:
        """RMS length of X's translation error implied by the covariance."""
        return float(np.linalg.norm(self.sigma_X_t_mm))

    @property
    def sigma_rotation_deg(self) -> float:
        """RMS angle of X's rotation error implied by the covariance."""
        return float(np.linalg.norm(self.sigma_X_r_deg))

    def to_json(self) -> dict[str, Any]:
        components: dict[str, Any] | None = None
        if self.uncertainty_X is not None and self.uncertainty_Z is not None:
            components = {
                self.x_name: self.uncertainty_X.to_json(),
                self.z_name: self.uncertainty_Z.to_json(),
                "sigma_px": self.sigma_px,
                "fk_accuracy": {
                    "translation_mm": self.robot_sigma_mm,
                    "rotation_deg": self.robot_sigma_deg,
                },
                "leave_k_out": None if self.leave_k_out is None else self.leave_k_out.to_json(),
                "combined_as": (
                    "per axis the model's sqrt(formal^2 + fk^2), or the leave-k-out spread "
                    "where it exceeds the model beyond its own 95 % noise (data_exceed_model)"
                ),
            }
        return {
            "setup": self.setup,
            "method": self.method,
            "refined": self.refined,
            self.x_name: {"matrix": self.X.tolist()},
            self.z_name: {"matrix": self.Z.tolist()},
            "rms_px": self.rms_px,
            "uncertainty": {
                self.x_name: {
                    "translation_mm": self.sigma_X_t_mm.tolist(),
                    "rotation_deg": self.sigma_X_r_deg.tolist(),
                },
                self.z_name: {
                    "translation_mm": self.sigma_Z_t_mm.tolist(),
                    "rotation_deg": self.sigma_Z_r_deg.tolist(),
                },
            },
            "uncertainty_components": components,
            "warnings": self.warnings,
            "per_view_rms_px": self.per_view_rms_px.tolist(),
            "initial": [{"method": s.method, "rms_px": s.rms_px} for s in self.initial],
        }


def link_of(setup: Setup) -> Link:
    """How the camera's parent and the board's parent are linked by the robot pose."""
    return "base_ee" if setup == "eye-to-hand" else "ee_base"


def robot_motions(T_base_ee: Sequence[Array], setup: Setup) -> list[Array]:
    """M_i of the chain T_camera_board = inv(X) M_i Z."""
    if setup == "eye-to-hand":
        return [np.asarray(T, dtype=np.float64) for T in T_base_ee]
    return [invert(T) for T in T_base_ee]


def check_motion(T_base_ee: Sequence[Array]) -> None:
    """DegenerateHandEye unless there are >= 3 poses whose relative rotations span two axes."""
    n = len(T_base_ee)
    if n < MIN_POSES:
        raise DegenerateHandEye(
            f"hand-eye needs at least {MIN_POSES} robot poses with the board in view, got {n}"
        )
    for i, T in enumerate(T_base_ee):
        try:
            validate_T(T)
        except GeometryError as e:
            raise DegenerateHandEye(f"robot pose {i} is not a rigid transform: {e}") from None
    R = np.stack([np.asarray(T, dtype=np.float64)[:3, :3] for T in T_base_ee])
    iu, ju = np.triu_indices(n, 1)
    # Every pair's relative rotation in one batch (the pairs grow as n^2).
    rv = Rotation.from_matrix(np.swapaxes(R[iu], -1, -2) @ R[ju]).as_rotvec().reshape(-1, 3)
    ang = np.linalg.norm(rv, axis=1)
    moved = ang > MIN_MOTION_RAD
    axes = rv[moved] / ang[moved, None]
    if len(axes) < 2:
        raise DegenerateHandEye(
            "the robot poses barely rotate (every relative rotation is under "
            f"{np.degrees(MIN_MOTION_RAD):.1f} deg); rotate the end effector between poses"
        )
    A = axes
    # The second singular value measures how far the axes leave one common line.
    s = np.linalg.svd(A, compute_uv=False)
    if s.size < 2 or s[1] / s[0] < np.sin(PARALLEL_AXES_RAD):
        raise DegenerateHandEye(
            "all robot rotations are about parallel axes, so the hand-eye translation along "
            "that axis cannot be determined; rotate the end effector about at least two "
            "different axes (tilt as well as roll)"
        )


def solve_possible(T_base_ee: Sequence[Array]) -> bool:
    """Whether ``check_motion`` accepts these poses."""
    try:
        check_motion(T_base_ee)
    except DegenerateHandEye:
        return False
    return True


def _average_T(Ts: Sequence[Array]) -> Array:
    R = average_rotations(np.stack([T[:3, :3] for T in Ts]))
    t = np.mean(np.stack([T[:3, 3] for T in Ts]), axis=0)
    return make_T(R, t)


def closed_form(
    method: str, motions: Sequence[Array], T_camera_board: Sequence[Array]
) -> tuple[Array, Array]:
    """(X, Z) of one OpenCV method for T_camera_board_i = inv(X) M_i Z."""
    if method in HAND_EYE_METHODS:
        G = [invert(M) for M in motions]  # OpenCV's "gripper2base"
        R_x, t_x = cv2.calibrateHandEye(
            [g[:3, :3] for g in G],
            [g[:3, 3].reshape(3, 1) for g in G],
            [c[:3, :3] for c in T_camera_board],
            [c[:3, 3].reshape(3, 1) for c in T_camera_board],
            method=HAND_EYE_METHODS[method],
        )
        X = make_T(_orthonormal(R_x), np.asarray(t_x).reshape(3))
        Z = _average_T([invert(M) @ X @ C for M, C in zip(motions, T_camera_board, strict=True)])
        return X, Z
    if method in ROBOT_WORLD_METHODS:
        R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(
            [c[:3, :3] for c in T_camera_board],
            [c[:3, 3].reshape(3, 1) for c in T_camera_board],
            [M[:3, :3] for M in motions],
            [M[:3, 3].reshape(3, 1) for M in motions],
            method=ROBOT_WORLD_METHODS[method],
        )
        A = make_T(_orthonormal(R_gc), np.asarray(t_gc).reshape(3))  # inv(X)
        # OpenCV's model: cTw = cTg gTb bTw, and it returns wTb ("base2world").
        Z = invert(make_T(_orthonormal(R_bw), np.asarray(t_bw).reshape(3)))
        return invert(A), Z
    raise BadInput(f"unknown hand-eye method {method!r}; use auto or one of {', '.join(METHODS)}")


def _orthonormal(R: object) -> Array:
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64).reshape(3, 3))
    Rn = U @ Vt
    if np.linalg.det(Rn) < 0:
        U[:, -1] *= -1
        Rn = U @ Vt
    return np.asarray(Rn, dtype=np.float64)


def _per_view_rms(res: Sequence[Array]) -> Array:
    return np.array([float(np.sqrt(np.mean(np.sum(r**2, axis=1)))) for r in res])


def _rms(res: Sequence[Array]) -> float:
    allr = np.concatenate(list(res))
    return float(np.sqrt(np.mean(np.sum(allr**2, axis=1))))


def calibrate_handeye(
    T_base_ee: Sequence[Array],
    detections: Sequence[CharucoDetection],
    camera: CameraModel,
    spec: CharucoSpec,
    *,
    setup: Setup = "eye-in-hand",
    method: str = "auto",
    refine: bool = True,
    loss: Loss = "soft_l1",
    robot_sigma_mm: float | None = 0.1,
    robot_sigma_deg: float | None = 0.01,
    leave_out: int | None = None,
    resolve_leave_out: bool = False,
) -> HandEyeResult:
    """Hand-eye from robot poses and board detections (one per pose, same order).

    ``method``: ``auto`` (every closed-form method, the best chain reprojection wins) or one of
    METHODS. ``robot_sigma_mm`` / ``robot_sigma_deg``: the robot's FK accuracy per axis
    (1 sigma), modelled in the refinement; None for both treats the poses as exact.
    ``leave_out``: poses per group of the leave-k-out spread (None: one up to 20 poses, then
    groups making 20; 0: none, the 1-sigma is then the model's alone). The spread is the
    one-step jackknife (one Gauss-Newton step per group from the solution, no re-solve) unless
    ``resolve_leave_out``, which re-solves every group (about one solve's time per group). Raises
    DegenerateHandEye (BadInput) for fewer than 3 poses or parallel rotations.
    """
    if leave_out is not None and leave_out < 0:
        raise BadInput(f"leave_out must be 0 (none) or a number of poses, got {leave_out}")
    if (robot_sigma_mm is None) != (robot_sigma_deg is None):
        raise BadInput("give both robot_sigma_mm and robot_sigma_deg, or neither (exact poses)")
    for name, v in (("robot_sigma_mm", robot_sigma_mm), ("robot_sigma_deg", robot_sigma_deg)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise BadInput(f"{name} must be a positive number (the FK accuracy), got {v}")
    if setup not in SETUPS:
        raise BadInput(f"setup must be one of {', '.join(SETUPS)}, got {setup!r}")
    if len(T_base_ee) != len(detections):
        raise BadInput(f"{len(T_base_ee)} robot poses but {len(detections)} detections")
    Ts = [np.asarray(T, dtype=np.float64) for T in T_base_ee]
    check_motion(Ts)
    C: list[Array] = []
    for i, d in enumerate(detections):
        try:
            C.append(board_pose(d, spec, camera).T_camera_board)
        except ValueError as e:
            raise BadInput(f"view {i}: {e}") from None
    motions = robot_motions(Ts, setup)
    link = link_of(setup)
    obs = [
        ChainObservation(camera=0, pose=i, link=link, obj=d.object_points(spec), px=d.corners_px)
        for i, d in enumerate(detections)
    ]
    methods = METHODS if method == "auto" else (method,)
    initial: list[InitialSolution] = []
    for m in methods:
        try:
            X0, Z0 = closed_form(m, motions, C)
        except cv2.error:
            continue
        rms = _rms(chain_residuals([camera], [X0], Z0, Ts, obs))
        initial.append(
            InitialSolution(method=m, X=X0, Z=Z0, rms_px=rms if np.isfinite(rms) else np.inf)
        )
    if not initial:
        raise DegenerateHandEye("no hand-eye method found a solution; the poses are degenerate")
    best = min(initial, key=lambda s: s.rms_px)
    if not refine:
        res = chain_residuals([camera], [best.X], best.Z, Ts, obs)
        nan3 = np.full(3, np.nan)
        return HandEyeResult(
            setup=setup,
            method=best.method,
            X=best.X,
            Z=best.Z,
            rms_px=_rms(res),
            sigma_X_t_mm=nan3,
            sigma_X_r_deg=nan3,
            sigma_Z_t_mm=nan3,
            sigma_Z_r_deg=nan3,
            per_view_rms_px=_per_view_rms(res),
            residuals_px=tuple(res),
            initial=tuple(initial),
            refined=False,
        )
    robot_sigma = None
    if robot_sigma_mm is not None and robot_sigma_deg is not None:
        robot_sigma = (robot_sigma_mm / 1000.0, float(np.radians(robot_sigma_deg)))
    pnp_rms = float(np.median([board_pose(d, spec, camera).rms_px for d in detections]))
    b = refine_chain(
        [camera],
        [best.X],
        best.Z,
        Ts,
        obs,
        robot_sigma=robot_sigma,
        loss=loss,
        sigma_px0=max(pnp_rms / np.sqrt(2.0), 0.02),
    )
    X1, Z1 = b.T_cparent_camera[0], b.T_bparent_board
    lin = chain_linearisation(
        camera, X1, Z1, Ts, obs, sigma_px=b.sigma_px, robot_sigma=robot_sigma, loss=loss
    )
    cov_px, cov_fk = lin.covariances()
    k = default_k(len(Ts)) if leave_out is None else leave_out
    cov_lko: list[Array] | None = None
    lko: LeaveKOut | None = None
    if k > 0 and len(Ts) // k >= 3:

        def solve(kept: list[int]) -> tuple[Array, Array] | None:
            Ts_k = [Ts[i] for i in kept]
            try:
                check_motion(Ts_k)
                bk = refine_chain(
                    [camera],
                    [X1],
                    Z1,
                    Ts_k,
                    [
                        ChainObservation(camera=0, pose=j, link=link, obj=obs[i].obj, px=obs[i].px)
                        for j, i in enumerate(kept)
                    ],
                    robot_sigma=robot_sigma,
                    loss=loss,
                    sigma_px0=b.sigma_px,
                )
            except (DegenerateHandEye, ValueError):
                return None
            return bk.T_cparent_camera[0], bk.T_bparent_board

        try:
            if resolve_leave_out:
                cov_lko, lko = jackknife(len(Ts), k, solve, [X1, Z1])
            else:
                c, lko = lin.leave_k_out(k, lambda kept: solve_possible([Ts[i] for i in kept]))
                cov_lko = [c[:6, :6], c[6:, 6:]]
        except ValueError:
            cov_lko, lko = None, None
    ux, uz = combine_X_Z(cov_px, cov_fk, cov_lko, lko)
    sxt, sxr = ux.total.translation_mm, ux.total.rotation_deg
    szt, szr = uz.total.translation_mm, uz.total.rotation_deg
    return HandEyeResult(
        setup=setup,
        method=best.method,
        X=X1,
        Z=Z1,
        rms_px=b.rms_px,
        sigma_X_t_mm=sxt,
        sigma_X_r_deg=sxr,
        sigma_Z_t_mm=szt,
        sigma_Z_r_deg=szr,
        per_view_rms_px=_per_view_rms(b.residuals_px),
        residuals_px=b.residuals_px,
        initial=tuple(initial),
        refined=True,
        uncertainty_X=ux,
        uncertainty_Z=uz,
        leave_k_out=lko,
        sigma_px=b.sigma_px,
        robot_sigma_mm=robot_sigma_mm,
        robot_sigma_deg=robot_sigma_deg,
    )
