"""The rig solve the recalibration routine calls: every camera of a rig at once.

Wrist cameras (parent ``ee``) are initialised by hand-eye against a board fixed in the base;
fixed cameras (parent ``base``) through the board's pose in the base frame that hand-eye found
(or, with the board on the end effector, by eye-to-hand, and wrist cameras through the board's
pose in the ee frame). Then one joint refinement (``bundle.refine_chain``) over every camera
pose, the board pose and, optionally, the robot poses' own errors, using every view.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from service.calibration.bundle import (
    ChainObservation,
    Link,
    Loss,
    refine_chain,
    sigma_mm_deg,
)
from service.calibration.handeye import DegenerateHandEye, calibrate_handeye
from service.calibration.model import CameraCalibration
from service.errors import BadInput
from service.geometry import average_rotations, invert, make_T
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, board_pose
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]
Parent = Literal["base", "ee"]
#: Views with fewer corners are not used by the rig solve.
MIN_VIEW_CORNERS = 6


@dataclass(frozen=True, slots=True, kw_only=True)
class RigCamera:
    """A camera to solve: its (already calibrated) intrinsics and its parent frame."""

    camera_id: str
    intrinsics: CameraModel
    parent: Parent
    serial: str = ""


@dataclass(frozen=True, slots=True, kw_only=True)
class RigView:
    """One camera's detection of the board at robot pose ``pose`` (index into T_base_ee)."""

    camera_id: str
    pose: int
    detection: CharucoDetection


@dataclass(frozen=True, slots=True, kw_only=True)
class RigSolution:
    """Camera poses in their parents and the board in its parent: what validation checks.

    sigma_t_mm / sigma_r_deg: per camera, (3,) 1-sigma per axis (zeros when not estimated).
    rms_px: per camera, over its views.
    """

    cameras: Mapping[str, CameraCalibration]
    board_parent: Parent
    T_bparent_board: Array = field(repr=False)
    sigma_t_mm: Mapping[str, Array] = field(default_factory=dict, repr=False)
    sigma_r_deg: Mapping[str, Array] = field(default_factory=dict, repr=False)
    rms_px: Mapping[str, float] = field(default_factory=dict)
    residuals_px: Mapping[str, tuple[Array, ...]] = field(default_factory=dict, repr=False)

    def to_json(self) -> dict[str, Any]:
        return {
            "cameras": [c.to_json() for c in self.cameras.values()],
            "board": {
                "parent": self.board_parent,
                "T_parent_board": {"matrix": self.T_bparent_board.tolist()},
            },
            "uncertainty": {
                cid: {
                    "translation_mm": self.sigma_t_mm[cid].tolist(),
                    "rotation_deg": self.sigma_r_deg[cid].tolist(),
                }
                for cid in self.sigma_t_mm
            },
            "rms_px": dict(self.rms_px),
        }


def link_between(camera_parent: str, board_parent: str) -> Link:
    """The robot link from the board's parent to the camera's parent."""
    if camera_parent == board_parent:
        return "same"
    return "base_ee" if camera_parent == "base" else "ee_base"


def _average_T(Ts: Sequence[Array]) -> Array:
    R = average_rotations(np.stack([T[:3, :3] for T in Ts]))
    return make_T(R, np.mean(np.stack([T[:3, 3] for T in Ts]), axis=0))


def _link_T(link: Link, T_base_ee: Array) -> Array:
    if link == "same":
        return np.eye(4)
    return T_base_ee if link == "base_ee" else invert(T_base_ee)


def solve_rig(
    cameras: Sequence[RigCamera],
    T_base_ee: Sequence[Array],
    views: Sequence[RigView],
    spec: CharucoSpec,
    *,
    board_parent: Parent = "base",
    robot_sigma_mm: float | None = 0.1,
    robot_sigma_deg: float | None = 0.01,
    loss: Loss = "soft_l1",
) -> RigSolution:
    """Solve every camera's pose and the board's, jointly.

    Needs at least one camera whose parent differs from the board's (it fixes the board pose by
    hand-eye, from at least 3 poses that rotate about two axes); every other camera needs at
    least one view. Raises BadInput (DegenerateHandEye) otherwise.
    """
    if board_parent not in ("base", "ee"):
        raise BadInput(f"board parent must be base or ee, got {board_parent!r}")
    by_id = {c.camera_id: c for c in cameras}
    if len(by_id) != len(cameras):
        raise BadInput("camera ids must be unique")
    for v in views:
        if v.camera_id not in by_id:
            raise BadInput(f"a view names camera {v.camera_id!r}, which is not in the rig")
        if not 0 <= v.pose < len(T_base_ee):
            raise BadInput(f"a view of {v.camera_id} names robot pose {v.pose}, out of range")
    Ts = [np.asarray(T, dtype=np.float64) for T in T_base_ee]
    # A view with a handful of corners pins nothing down and can break PnP.
    views = [v for v in views if v.detection.n_corners >= MIN_VIEW_CORNERS]
    per_cam: dict[str, list[RigView]] = {c.camera_id: [] for c in cameras}
    for v in views:
        per_cam[v.camera_id].append(v)
    # 1. the anchor: the hand-eye camera with the most views fixes the board's pose.
    movers = [c for c in cameras if c.parent != board_parent and len(per_cam[c.camera_id]) >= 3]
    if not movers:
        raise DegenerateHandEye(
            "the rig solve needs a camera that moves relative to the board (a wrist camera with "
            "the board on the table, or a fixed camera with the board on the end effector) that "
            "saw the board at 3 or more poses"
        )
    setup = "eye-in-hand" if board_parent == "base" else "eye-to-hand"
    init: dict[str, Array] = {}
    Z: Array | None = None
    for cam in sorted(movers, key=lambda c: -len(per_cam[c.camera_id])):
        vs = per_cam[cam.camera_id]
        he = calibrate_handeye(
            [Ts[v.pose] for v in vs],
            [v.detection for v in vs],
            cam.intrinsics,
            spec,
            setup=setup,  # type: ignore[arg-type]
            refine=False,
        )
        init[cam.camera_id] = he.X
        if Z is None:
            Z = he.Z
    assert Z is not None  # movers is not empty
    # 2. every other camera through the board's pose.
    for cam in cameras:
        if cam.camera_id in init:
            continue
        vs = per_cam[cam.camera_id]
        if not vs:
            raise BadInput(f"camera {cam.camera_id} has no view of the board; it cannot be solved")
        link = link_between(cam.parent, board_parent)
        cands = [
            _link_T(link, Ts[v.pose])
            @ Z
            @ invert(board_pose(v.detection, spec, cam.intrinsics).T_camera_board)
            for v in vs
        ]
        init[cam.camera_id] = _average_T(cands)
    # 3. one joint refinement.
    index = {c.camera_id: i for i, c in enumerate(cameras)}
    obs = [
        ChainObservation(
            camera=index[v.camera_id],
            pose=v.pose,
            link=link_between(by_id[v.camera_id].parent, board_parent),
            obj=v.detection.object_points(spec),
            px=v.detection.corners_px,
        )
        for v in views
    ]
    robot_sigma = None
    if robot_sigma_mm is not None and robot_sigma_deg is not None:
        robot_sigma = (robot_sigma_mm / 1000.0, float(np.radians(robot_sigma_deg)))
    b = refine_chain(
        [c.intrinsics for c in cameras],
        [init[c.camera_id] for c in cameras],
        Z,
        Ts,
        obs,
        robot_sigma=robot_sigma,
        loss=loss,
    )
    cals: dict[str, CameraCalibration] = {}
    st: dict[str, Array] = {}
    sr: dict[str, Array] = {}
    rms: dict[str, float] = {}
    res: dict[str, tuple[Array, ...]] = {}
    for i, c in enumerate(cameras):
        mine = [b.residuals_px[k] for k, o in enumerate(obs) if o.camera == i]
        allr = np.concatenate(mine)
        rms[c.camera_id] = float(np.sqrt(np.mean(np.sum(allr**2, axis=1))))
        res[c.camera_id] = tuple(mine)
        st[c.camera_id], sr[c.camera_id] = sigma_mm_deg(b.cov_camera[i])
        cals[c.camera_id] = CameraCalibration(
            camera_id=c.camera_id,
            serial=c.serial,
            intrinsics=c.intrinsics,
            parent=c.parent,
            T_parent_camera=b.T_cparent_camera[i],
            rms_px=rms[c.camera_id],
        )
    return RigSolution(
        cameras=cals,
        board_parent=board_parent,
        T_bparent_board=b.T_bparent_board,
        sigma_t_mm=st,
        sigma_r_deg=sr,
        rms_px=rms,
        residuals_px=res,
    )
