"""Named simulated rigs: ``tabletop`` and ``head-stereo``, and their ground-truth document.

The tabletop rig mirrors API.md's example configuration (rig ``arm-1``): a 1280x720 pinhole
wrist camera, a 1280x720 rational overhead camera, the 8x6 board of 34.5 mm squares with
26 mm DICT_6X6_250 markers, tag36h11 tags 0-3 of 60 mm and an end-effector tag 20 of 40 mm;
a third, fisheye side camera makes the three camera models of API.md all present. Every value
of the rigs lives in this module.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.geometry import make_T, rvec_to_R
from service.sim.scene import Imaging, Scene, SimBoard, SimCamera, SimTag
from service.sim.trajectory import Trajectory, look_at, recording_motion
from service.vision.camera import CameraModel
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]

#: API.md's example board (config key names in ``truth.json``).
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


def _K(f: float, w: int, h: int) -> Array:
    return np.array(
        [[f, 0.0, (w - 1) / 2 + 3.2], [0.0, f * 1.0005, (h - 1) / 2 - 2.1], [0.0, 0.0, 1.0]]
    )


def wrist_model() -> CameraModel:
    """The tabletop wrist camera: 1280x720 pinhole (plumb_bob), 69 degrees horizontal FOV."""
    return CameraModel(
        model="pinhole",
        width=1280,
        height=720,
        K=_K(910.0, 1280, 720),
        dist=np.array([-0.11, 0.075, 0.0004, -0.0003, -0.018]),
    )


def overhead_model() -> CameraModel:
    """The tabletop overhead camera: 1280x720 rational polynomial."""
    return CameraModel(
        model="rational",
        width=1280,
        height=720,
        K=_K(880.0, 1280, 720),
        dist=np.array([2.0, 0.8, 0.0003, 0.0002, 0.03, 2.3, 1.3, 0.2]),
    )


def side_model() -> CameraModel:
    """The tabletop side camera: 1280x720 fisheye (equidistant), about 120 degrees across."""
    return CameraModel(
        model="fisheye",
        width=1280,
        height=720,
        K=_K(560.0, 1280, 720),
        dist=np.array([0.04, -0.012, 0.003, -0.0008]),
    )


R_TOOL_DOWN = rvec_to_R([np.pi, 0.0, 0.0])  # ee z (the tool axis) pointing down at the table
T_EE_WRIST = make_T(rvec_to_R([np.deg2rad(-12.0), 0.0, 0.0]), [0.0, -0.065, 0.035])
T_BASE_HOME = make_T(R_TOOL_DOWN, [0.48, 0.04, 0.42])
#: Board lying face up on the table: its z (into the print) points down, x along base x.
T_BASE_BOARD = make_T(R_TOOL_DOWN, [0.36, 0.10, 0.0])
T_BASE_TAGS = {
    0: make_T(rvec_to_R([0, 0, 0.2]), [0.28, 0.26, 0.0]),
    1: make_T(rvec_to_R([0, 0, -0.4]), [0.74, 0.27, 0.0]),
    2: make_T(rvec_to_R([0, 0, 1.3]), [0.76, -0.25, 0.0]),
    3: make_T(rvec_to_R([0, 0, 2.5]), [0.27, -0.24, 0.0]),
}
#: The end-effector tag on top of the flange, facing up (towards the overhead camera).
T_EE_TAG = make_T(rvec_to_R([np.pi, 0.0, 0.0]), [0.0, 0.03, -0.04])
T_BASE_OVERHEAD = look_at([0.52, 0.02, 1.1], [0.52, 0.0, 0.0], up=[-1.0, 0.0, 0.0])
T_BASE_SIDE = look_at([0.95, 0.45, 0.6], [0.5, 0.0, 0.05])


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Scenario:
    """A scene and the motion of its end effector (the robot's, or the hand holding a board)."""

    name: str
    scene: Scene
    trajectory: Trajectory
    frame_rate_hz: float
    has_robot: bool
    description: str


def tabletop(seed: int = 0, duration_s: float = 60.0) -> Scenario:
    """1 wrist + 2 fixed cameras, 4 fixed tags of 60 mm, the board on the table, an ee tag."""
    cams = (
        SimCamera(camera_id="wrist", model=wrist_model(), parent="ee", T_parent_camera=T_EE_WRIST),
        SimCamera(
            camera_id="overhead",
            model=overhead_model(),
            parent="base",
            T_parent_camera=T_BASE_OVERHEAD,
        ),
        SimCamera(camera_id="side", model=side_model(), parent="base", T_parent_camera=T_BASE_SIDE),
    )
    fixed = [
        SimTag(tag_id=i, size_m=FIXED_TAG_SIZE_M, parent="base", T_parent_tag=T_BASE_TAGS[i])
        for i in FIXED_TAG_IDS
    ]
    ee_tag = SimTag(tag_id=EE_TAG_ID, size_m=EE_TAG_SIZE_M, parent="ee", T_parent_tag=T_EE_TAG)
    tags = (*fixed, ee_tag)
    scene = Scene(
        cameras=cams,
        board=SimBoard(spec=TABLETOP_BOARD, parent="base", T_parent_board=T_BASE_BOARD),
        tags=tags,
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
        description="arm on a table: wrist (pinhole), overhead (rational), side (fisheye); board, 4 tags",
    )


T_BASE_HEAD_LEFT = look_at([0.0, 0.0, 1.5], [1.0, 0.0, 1.5])
T_LEFT_RIGHT = make_T(rvec_to_R([0.002, -0.004, 0.001]), [0.065, 0.0004, -0.0003])


def head_stereo(seed: int = 0, duration_s: float = 60.0) -> Scenario:
    """A humanoid-head stereo pair (right's parent is the left camera), no robot; the board is
    held by a hand ("ee" here is the hand; its poses are ground truth, not FK)."""
    w, h = TABLETOP_BOARD.size_m()
    left = CameraModel(
        model="pinhole",
        width=1280,
        height=720,
        K=_K(900.0, 1280, 720),
        dist=np.array([-0.09, 0.06, 0.0002, 0.0001, -0.01]),
    )
    right = CameraModel(
        model="pinhole",
        width=1280,
        height=720,
        K=_K(905.0, 1280, 720),
        dist=np.array([-0.085, 0.055, -0.0002, 0.0002, -0.008]),
    )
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
