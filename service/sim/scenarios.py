"""Named simulated rigs: ``tabletop`` and ``head-stereo``, and their ground-truth document.

The tabletop rig is rig ``arm-1`` of ``config/example.yaml`` (a test keeps the two equal):
camera ids, resolutions, models and nominal mountings (hfov, T_parent_camera), the 8x6 board of
34.5 mm squares with 26 mm DICT_6X6_250 markers, tag36h11 tags 0-3 of 60 mm at their nominal
places and the 40 mm end-effector tag 20. The configuration gives no board position: the board
lies face up at the table centre, under the recalibration ring. The *true* cameras differ from
the nominal ones the way real ones do (distortion, an off-centre principal point, fy != fx);
``tabletop(ideal=True)`` renders exactly the nominal numbers instead. Every value of the rigs
lives in this module.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.geometry import T_from_quat_xyzw, make_T, rvec_to_R
from service.sim.scene import Imaging, Scene, SimBoard, SimCamera, SimTag
from service.sim.trajectory import Trajectory, look_at, recording_motion
from service.vision.camera import CameraModel, ModelName
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]

#: The example rig's board (config key names in ``truth.json``).
TABLETOP_BOARD = CharucoSpec(
    squares_x=8,
    squares_y=6,
    square_length_m=0.0345,
    marker_length_m=0.026,
    dictionary="DICT_6X6_250",
)
TAG_FAMILY = "tag36h11"
FIXED_TAG_SIZE_M = 0.060
FIXED_TAG_IDS = (0, 1, 2, 3)
EE_TAG_ID, EE_TAG_SIZE_M = 20, 0.040
FRAME_RATE_HZ = 10.0


def _quat_pose(t: list[float], q_xyzw: list[float]) -> Array:
    return T_from_quat_xyzw(np.array(t), np.array(q_xyzw))


@dataclass(frozen=True, slots=True, kw_only=True)
class NominalCamera:
    """A camera of config/example.yaml: what the drawings say."""

    camera_id: str
    parent: str
    width: int
    height: int
    model: ModelName
    hfov_deg: float
    T_parent_camera: Array


#: rig arm-1 of config/example.yaml
TABLETOP_CAMERAS = (
    NominalCamera(
        camera_id="wrist",
        parent="ee",
        width=1280,
        height=720,
        model="pinhole",
        hfov_deg=87.0,
        T_parent_camera=_quat_pose([0.0, 0.065, 0.035], [0.130526, 0.0, 0.0, 0.991445]),
    ),
    NominalCamera(
        camera_id="overhead",
        parent="base",
        width=1920,
        height=1080,
        model="rational",
        hfov_deg=70.0,
        T_parent_camera=_quat_pose([0.55, 0.0, 1.25], [0.707107, 0.707107, 0.0, 0.0]),
    ),
    NominalCamera(
        camera_id="side",
        parent="base",
        width=1280,
        height=800,
        model="pinhole",
        hfov_deg=65.0,
        T_parent_camera=_quat_pose([0.55, -0.95, 0.55], [-0.856080, 0.0, 0.0, 0.516843]),
    ),
)
T_BASE_TAGS = {
    0: _quat_pose([0.35, -0.25, 0.0], [0.0, 0.0, 0.0, 1.0]),
    1: _quat_pose([0.75, -0.25, 0.0], [0.0, 0.0, 0.0, 1.0]),
    2: _quat_pose([0.75, 0.25, 0.0], [0.0, 0.0, 0.0, 1.0]),
    3: _quat_pose([0.35, 0.25, 0.0], [0.0, 0.0, 0.0, 1.0]),
}
#: The end-effector tag on the gripper's side plate, seen by the fixed cameras.
T_EE_TAG = _quat_pose([0.0, -0.05, 0.06], [0.0, 0.707107, 0.0, 0.707107])
R_TOOL_DOWN = rvec_to_R([np.pi, 0.0, 0.0])  # ee z (the tool axis) pointing down at the table
#: Centre of the recalibration ring of config/example.yaml, the recording motion's home; yawed
#: so that the end-effector tag on the side plate faces the side camera.
T_BASE_HOME = make_T(rvec_to_R([0.0, 0.0, -np.pi / 2]) @ R_TOOL_DOWN, [0.55, 0.0, 0.42])
#: Board lying face up at the table centre: its z (into the print) points down, x along base x.
_W, _H = TABLETOP_BOARD.size_m()
T_BASE_BOARD = make_T(R_TOOL_DOWN, [0.55 - _W / 2, _H / 2, 0.0])
T_EE_WRIST = TABLETOP_CAMERAS[0].T_parent_camera
T_BASE_OVERHEAD = TABLETOP_CAMERAS[1].T_parent_camera
T_BASE_SIDE = TABLETOP_CAMERAS[2].T_parent_camera

#: How the true lenses differ from the nominal ones: distortion per camera (OpenCV order),
#: principal point offset (px) and fy / fx.
TRUE_DISTORTION: dict[str, list[float]] = {
    "wrist": [-0.11, 0.075, 0.0004, -0.0003, -0.018],
    "overhead": [2.0, 0.8, 0.0003, 0.0002, 0.03, 2.3, 1.3, 0.2],
    "side": [-0.09, 0.06, -0.0002, 0.0003, -0.012],
}
_PP_OFFSET_PX = (3.2, -2.1)
_FY_OVER_FX = 1.0005


def camera_model(
    model: ModelName,
    width: int = 1280,
    height: int = 720,
    hfov_deg: float | None = None,
    dist: list[float] | None = None,
    *,
    ideal: bool = False,
) -> CameraModel:
    """A realistic camera: focal from ``hfov_deg`` (default 70, fisheye 120), principal point a
    few pixels off centre, the given (or a typical) distortion. ``ideal``: centred, no
    distortion, fx = fy (what config's nominal intrinsics are)."""
    typical = {
        "pinhole": [-0.11, 0.075, 0.0004, -0.0003, -0.018],
        "rational": [2.0, 0.8, 0.0003, 0.0002, 0.03, 2.3, 1.3, 0.2],
        "fisheye": [0.04, -0.012, 0.003, -0.0008],
    }
    fov = math.radians(
        hfov_deg if hfov_deg is not None else (120.0 if model == "fisheye" else 70.0)
    )
    # equidistant fisheye: r = f * theta; the others: r = f * tan(theta) (ignoring distortion)
    f = (width / 2) / (fov / 2) if model == "fisheye" else (width / 2) / math.tan(fov / 2)
    cx, cy = (width - 1) / 2, (height - 1) / 2
    if ideal:
        K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        d = np.zeros(len(typical[model]))
    else:
        K = np.array(
            [
                [f, 0.0, cx + _PP_OFFSET_PX[0]],
                [0.0, f * _FY_OVER_FX, cy + _PP_OFFSET_PX[1]],
                [0.0, 0.0, 1.0],
            ]
        )
        d = np.array(dist if dist is not None else typical[model], dtype=np.float64)
    return CameraModel(model=model, width=width, height=height, K=K, dist=d)


def wrist_model() -> CameraModel:
    """A 1280x720 pinhole (plumb_bob) camera, 70 degrees across: the acceptance pinhole."""
    return camera_model("pinhole")


def overhead_model() -> CameraModel:
    """A 1280x720 rational-polynomial camera, 70 degrees across: the acceptance rational."""
    return camera_model("rational")


def side_model() -> CameraModel:
    """A 1280x720 equidistant fisheye, 120 degrees across: the acceptance fisheye."""
    return camera_model("fisheye")


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Scenario:
    """A scene and the motion of its end effector (the robot's, or the hand holding a board)."""

    name: str
    scene: Scene
    trajectory: Trajectory
    frame_rate_hz: float
    has_robot: bool
    description: str


def tabletop(seed: int = 0, duration_s: float = 60.0, *, ideal: bool = False) -> Scenario:
    """Rig arm-1 of config/example.yaml: wrist (pinhole), overhead (rational, 1920x1080) and
    side (pinhole, 1280x800) cameras, 4 fixed tags of 60 mm, the board on the table and the
    end-effector tag. ``ideal``: the cameras are exactly the nominal ones (no distortion)."""
    cams = tuple(
        SimCamera(
            camera_id=c.camera_id,
            model=camera_model(
                c.model, c.width, c.height, c.hfov_deg, TRUE_DISTORTION[c.camera_id], ideal=ideal
            ),
            parent=c.parent,
            T_parent_camera=c.T_parent_camera,
        )
        for c in TABLETOP_CAMERAS
    )
    fixed = [
        SimTag(tag_id=i, size_m=FIXED_TAG_SIZE_M, parent="base", T_parent_tag=T_BASE_TAGS[i])
        for i in FIXED_TAG_IDS
    ]
    ee_tag = SimTag(tag_id=EE_TAG_ID, size_m=EE_TAG_SIZE_M, parent="ee", T_parent_tag=T_EE_TAG)
    scene = Scene(
        cameras=cams,
        board=SimBoard(spec=TABLETOP_BOARD, parent="base", T_parent_board=T_BASE_BOARD),
        tags=(*fixed, ee_tag),
        imaging=Imaging(exposure_s=0.004),
        table_z_m=0.0,
        texture_seed=seed,
    )
    traj = recording_motion(
        T_BASE_HOME,
        np.random.default_rng([seed, 7]),
        duration_s=duration_s,
        reach_m=0.1,
        max_rotation_rad=0.3,
    )
    return Scenario(
        name="tabletop",
        scene=scene,
        trajectory=traj,
        frame_rate_hz=FRAME_RATE_HZ,
        has_robot=True,
        description="rig arm-1 of config/example.yaml: wrist, overhead, side; board, 4 tags",
    )


T_BASE_HEAD_LEFT = look_at([0.0, 0.0, 1.5], [1.0, 0.0, 1.5])
T_LEFT_RIGHT = make_T(rvec_to_R([0.002, -0.004, 0.001]), [0.065, 0.0004, -0.0003])


def head_stereo(seed: int = 0, duration_s: float = 60.0) -> Scenario:
    """A humanoid-head stereo pair (right's parent is the left camera), no robot; the board is
    held by a hand ("ee" here is the hand; its poses are ground truth, not FK)."""
    w, h = TABLETOP_BOARD.size_m()
    left = camera_model("pinhole", hfov_deg=70.0, dist=[-0.09, 0.06, 0.0002, 0.0001, -0.01])
    right = camera_model("pinhole", hfov_deg=69.7, dist=[-0.085, 0.055, -0.0002, 0.0002, -0.008])
    cams = (
        SimCamera(camera_id="left", model=left, parent="base", T_parent_camera=T_BASE_HEAD_LEFT),
        SimCamera(camera_id="right", model=right, parent="left", T_parent_camera=T_LEFT_RIGHT),
    )
    # hand frame at the board centre, with the board's axes (z away from the head)
    board = SimBoard(
        spec=TABLETOP_BOARD, parent="ee", T_parent_board=make_T(np.eye(3), [-w / 2, -h / 2, 0.0])
    )
    home = make_T(T_BASE_HEAD_LEFT[:3, :3], [0.65, -0.03, 1.5])
    traj = recording_motion(
        home,
        np.random.default_rng([seed, 11]),
        duration_s=duration_s,
        speed_m_s=0.1,
        fast_speed_m_s=0.3,
        reach_m=0.12,
        max_rotation_rad=0.5,
    )
    scene = Scene(
        cameras=cams,
        board=board,
        imaging=Imaging(exposure_s=0.006),
        table_z_m=None,
        texture_seed=seed,
    )
    return Scenario(
        name="head-stereo",
        scene=scene,
        trajectory=traj,
        frame_rate_hz=FRAME_RATE_HZ,
        has_robot=False,
        description="stereo head (left, right <- left), board moved by hand, no robot",
    )


SCENARIOS: dict[str, Callable[..., Scenario]] = {"tabletop": tabletop, "head-stereo": head_stereo}


def scenario(name: str, seed: int = 0, duration_s: float = 60.0) -> Scenario:
    """The scenario called ``name`` (ValueError listing the known names otherwise)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {sorted(SCENARIOS)}")
    return SCENARIOS[name](seed=seed, duration_s=duration_s)


def _pose_json(T: Array) -> dict[str, Any]:
    return {"matrix": [[float(x) for x in row] for row in np.asarray(T)]}


def truth_document(sc: Scenario, frames: list[dict[str, Any]]) -> dict[str, Any]:
    """The ``truth.json`` of API.md for ``sc`` (poses at t = 0) with the given frame records."""
    scene = sc.scene
    cams = {
        c.camera_id: {
            "width": c.model.width,
            "height": c.model.height,
            "model": c.model.model,
            "K": [[float(x) for x in row] for row in c.model.K],
            "dist": [float(x) for x in c.model.dist],
            "parent": c.parent,
            "T_parent_camera": _pose_json(scene.T_parent_camera(c.camera_id, 0.0)),
            "time_offset_s": scene.clock_offset_s(c.camera_id, 0.0),
        }
        for c in scene.cameras
    }
    doc: dict[str, Any] = {"scenario": sc.name, "has_robot": sc.has_robot, "cameras": cams}
    if scene.board is not None:
        s = scene.board.spec
        doc["board"] = {
            "squares_x": s.squares_x,
            "squares_y": s.squares_y,
            "square_length": s.square_length_m,
            "marker_length": s.marker_length_m,
            "dictionary": s.dictionary,
            "legacy_pattern": s.legacy_pattern,
            "parent": scene.board.parent,
            "T_parent_board": _pose_json(scene.board.T_parent_board),
        }
    eye = np.eye(4)
    doc["tags"] = [
        {
            "id": t.tag_id,
            "size": t.size_m,
            "family": t.family,
            "T_base_tag": _pose_json(scene.T_base_tag(t.tag_id, eye, 0.0)),
        }
        for t in scene.tags
        if t.parent == "base"
    ]
    ee_tags = [t for t in scene.tags if t.parent == "ee"]
    if ee_tags:
        t = ee_tags[0]
        doc["ee_tag"] = {
            "id": t.tag_id,
            "size": t.size_m,
            "family": t.family,
            "T_ee_tag": _pose_json(t.T_parent_tag),
        }
    doc["frames"] = frames
    return doc
