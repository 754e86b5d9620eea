"""The tabletop rig (``arm-1``) as a simulated recalibration target: for tests, benches, demos.

``SimRig`` puts together the rendered scene (cameras at a chosen size, perturbations applied),
the simulated robot on a ``CaptureClock``, the capture loop feeding a ``FrameCollectors``, the
rig configuration with recalibration poses that show every camera the board, and the true
calibration before the perturbations (what an operator had imported).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from service.calibration.model import CameraCalibration
from service.config import RigConfig
from service.config.pose import Pose
from service.geometry import make_T, rvec_to_R
from service.recalibration.collector import FrameCollectors
from service.recalibration.simcapture import CaptureClock, SimCapture, scaled_scene
from service.robots import MotionLimits, SimRobot
from service.sim import Perturbation, Scene, recalibration_poses, tabletop
from service.sim.scenarios import T_BASE_BOARD, T_BASE_HOME, T_EE_WRIST, TABLETOP_BOARD

Array = NDArray[np.float64]

#: Render sizes of the tests: the wrist camera, 0.35-0.5 m from the board, at 640x480.
WRIST_640: dict[str, tuple[int, int]] = {"wrist": (640, 480)}
#: Robot time at which simulated runs start (the robot's clock is not 0 on a real rig either).
START_S = 1_000.0


def board_centre() -> Array:
    """A frame at the board's centre whose z points out of the printed face."""
    w_m, h_m = TABLETOP_BOARD.size_m()
    return T_BASE_BOARD @ make_T(rvec_to_R([np.pi, 0.0, 0.0]), [w_m / 2, h_m / 2, 0.0])


def board_poses(n: int, *, seed: int = 1, size: tuple[int, int] = (640, 480)) -> list[Array]:
    """``n`` T_base_ee poses whose wrist camera sees the whole board (and so do the others)."""
    wrist = next(c for c in tabletop().scene.cameras if c.camera_id == "wrist")
    return recalibration_poses(
        board_centre(),
        T_EE_WRIST,
        wrist.model.scaled(*size),
        np.random.default_rng(seed),
        n=n,
        distance_m=(0.35, 0.5),
        max_tilt_rad=np.deg2rad(35.0),
        board_points_board=TABLETOP_BOARD.corners_board(),
        T_base_board=T_BASE_BOARD,
    )


def true_cameras(scene: Scene, t_s: float) -> list[CameraCalibration]:
    """Every camera of ``scene`` as it truly is at ``t_s`` (perturbations applied)."""
    return [
        CameraCalibration(
            camera_id=c.camera_id,
            serial="",
            intrinsics=scene.camera_model(c.camera_id, t_s),
            parent=c.parent,
            T_parent_camera=scene.T_parent_camera(c.camera_id, t_s),
            rms_px=None,
            time_offset_s=0.0,
        )
        for c in scene.cameras
    ]


@dataclass(kw_only=True, eq=False)
class SimRig:
    """A simulated arm-1 ready for a run: scene, clock, robot, capture, config, truth."""

    rig: RigConfig
    scene: Scene
    clock: CaptureClock
    robot: SimRobot
    collectors: FrameCollectors
    capture: SimCapture
    nominal: list[CameraCalibration] = field(default_factory=list)

    def truth(self) -> list[CameraCalibration]:
        return true_cameras(self.scene, self.clock.now())

    def track(self, t0_s: float, t1_s: float, rate_hz: float = 100.0) -> tuple[Array, Array]:
        """The encoder's poses between two times at ``rate_hz`` (what robot states carry)."""
        t = np.arange(np.ceil(t0_s * rate_hz), np.floor(t1_s * rate_hz) + 1) / rate_hz
        return t, np.stack([self.robot.pose_at(float(x)) for x in t]) if t.size else np.zeros(
            (0, 4, 4)
        )


def make_sim_rig(
    rig: RigConfig,
    *,
    n_poses: int = 12,
    holdout: int = 3,
    perturbations: tuple[Perturbation, ...] = (),
    sizes: Mapping[str, tuple[int, int]] | None = None,
    seed: int = 0,
    pose_seed: int = 1,
    collectors: FrameCollectors | None = None,
    limits: MotionLimits | None = None,
    frame_rate_hz: float = 10.0,
) -> SimRig:
    """The tabletop scene with ``perturbations``, driven from ``START_S``.

    ``sizes``: render sizes per camera (default: the wrist at 640x480, the fixed cameras at
    their own size: 1.1-1.3 m from the board, their markers need every pixel to be decoded).

    ``rig`` (arm-1 of config/example.yaml) gets ``n_poses`` board-viewing poses and ``holdout``.
    ``nominal`` is the unperturbed truth: what the active version holds before the run.
    """
    sizes = dict(WRIST_640 if sizes is None else sizes)
    base = scaled_scene(tabletop(seed=seed).scene, sizes)
    scene = base.with_perturbations(*perturbations)
    poses = board_poses(n_poses, seed=pose_seed, size=sizes.get("wrist", (1280, 720)))
    recal = rig.recalibration.model_copy(
        update={"poses": [Pose.of(T) for T in poses], "holdout": holdout}
    )
    rig = rig.model_copy(update={"recalibration": recal})
    clock = CaptureClock(START_S)
    robot = SimRobot(T_base_ee=T_BASE_HOME, clock=clock, limits=limits)
    collectors = collectors if collectors is not None else FrameCollectors()
    capture = SimCapture(
        scene=scene,
        robot=robot,
        collectors=collectors,
        rig_id=rig.id,
        frame_rate_hz=frame_rate_hz,
        seed=seed,
    ).attach(clock)
    return SimRig(
        rig=rig,
        scene=scene,
        clock=clock,
        robot=robot,
        collectors=collectors,
        capture=capture,
        nominal=true_cameras(base, START_S),
    )
