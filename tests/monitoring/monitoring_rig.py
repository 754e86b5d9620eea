"""A small simulated rig for the monitor tests: rendered 640x480 frames, detected for real.

One fixed camera looks at four 60 mm tags on the table from about 0.8 m; one wrist camera looks
down at them from about 0.4 m while the end effector moves. Frames are rendered by service.sim
and go through service.vision.apriltag, so every monitor sees real detections.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from service.calibration.model import CameraCalibration, TagReference
from service.geometry import make_T, rvec_to_R
from service.monitoring import FrameTags, RobotTrajectory
from service.sim.perturb import Perturbation
from service.sim.render import render_frame
from service.sim.scene import Scene, SimCamera, SimTag
from service.vision.apriltag import DetectorConfig, detect_tags, expected_corners_px
from service.vision.camera import CameraModel

Array = NDArray[np.float64]

TAG_SIZE_M = 0.06
TAG_IDS = (0, 1, 2, 3)
TAG_CENTRE = np.array([0.55, 0.0, 0.0])
WIDTH, HEIGHT = 640, 480
DETECTOR = DetectorConfig()


def look_at(
    eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0, 0, 1)
) -> Array:
    """T_base_cam of an OpenCV camera at ``eye`` looking at ``target``."""
    e = np.asarray(eye, float)
    z = np.asarray(target, float) - e
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    return make_T(np.column_stack([x, np.cross(z, x), z]), e)


def pinhole(fx: float, k1: float = 0.0) -> CameraModel:
    K = np.array([[fx, 0, (WIDTH - 1) / 2], [0, fx, (HEIGHT - 1) / 2], [0, 0, 1.0]])
    dist = np.array([k1, 0.0, 0.0, 0.0, 0.0])
    return CameraModel(model="pinhole", width=WIDTH, height=HEIGHT, K=K, dist=dist)


FIXED_MODEL = pinhole(700.0, k1=0.01)
# Each lens has its own distortion: service.sim's ray-map cache shares rays between same-size
# models of one distortion (rescaling by K), which blanks the edges of a wider view derived
# from a narrower one.
WRIST_MODEL = pinhole(520.0, k1=-0.03)
T_BASE_FIXED = look_at([0.55, -0.6, 0.55], TAG_CENTRE)
#: Wrist camera on the flange: 50 mm off-axis, looking along the ee's z (down when the ee is).
T_EE_WRIST = make_T(rvec_to_R([0.0, 0.0, 0.3]), [0.05, 0.0, 0.03])
#: The end effector pointing down (its z along -z of base).
R_BASE_EE_DOWN = rvec_to_R([np.pi, 0.0, 0.0])


def tags() -> tuple[SimTag, ...]:
    return tuple(
        SimTag(
            tag_id=i,
            size_m=TAG_SIZE_M,
            parent="base",
            T_parent_tag=make_T(
                np.eye(3), TAG_CENTRE + np.array([0.1 * (i % 2 * 2 - 1), 0.1 * (i // 2 * 2 - 1), 0])
            ),
        )
        for i in TAG_IDS
    )


EE_TAG_ID = 20
EE_TAG_SIZE_M = 0.04
#: The ee tag on the flange's side, facing -y of base (the fixed camera) when the ee points down.
T_EE_TAG = make_T(np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]), [0.0, 0.05, 0.05])


def scene(
    perturbations: Sequence[Perturbation] = (),
    *,
    fixed_model: CameraModel = FIXED_MODEL,
    ee_tag: bool = False,
    extra_cameras: Sequence[SimCamera] = (),
) -> Scene:
    ee = (SimTag(tag_id=EE_TAG_ID, size_m=EE_TAG_SIZE_M, parent="ee", T_parent_tag=T_EE_TAG),)
    return Scene(
        cameras=(
            SimCamera(
                camera_id="fixed", model=fixed_model, parent="base", T_parent_camera=T_BASE_FIXED
            ),
            SimCamera(
                camera_id="wrist", model=WRIST_MODEL, parent="ee", T_parent_camera=T_EE_WRIST
            ),
            *extra_cameras,
        ),
        tags=tags() + (ee if ee_tag else ()),
        perturbations=tuple(perturbations),
        table_z_m=None,
    )


def calibration(camera_id: str, sc: Scene | None = None) -> CameraCalibration:
    """The pinned calibration: the scene's nominal cameras (no perturbation)."""
    cam = (sc or scene()).camera(camera_id)
    return CameraCalibration(
        camera_id=camera_id,
        serial="sim",
        intrinsics=cam.model,
        parent=cam.parent,
        T_parent_camera=cam.T_parent_camera,
    )


def true_rig_references() -> list[TagReference]:
    return [
        TagReference(tag_id=t.tag_id, camera_id=None, T_base_tag=t.T_parent_tag) for t in tags()
    ]


def detect_frame(
    sc: Scene,
    camera_id: str,
    T_base_ee: Array,
    t_s: float,
    rng: np.random.Generator,
    cal: CameraCalibration,
    sizes: dict[int, float] | None = None,
) -> FrameTags:
    """Render what ``camera_id`` sees at robot time ``t_s`` and detect its tags.

    Fixed cameras search the regions where the pinned calibration puts the fixed tags first."""
    img = render_frame(sc, camera_id, T_base_ee, t_s, rng)
    expected = None
    if cal.parent == "base":
        T_cam_base = np.linalg.inv(cal.T_parent_camera)
        expected = {
            t.tag_id: expected_corners_px(cal.intrinsics, T_cam_base @ t.T_parent_tag, TAG_SIZE_M)
            for t in tags()
        }
    sizes = sizes or dict.fromkeys(TAG_IDS, TAG_SIZE_M)
    dets = detect_tags(img, cal.intrinsics, size_m=sizes, cfg=DETECTOR, expected_px=expected)
    return FrameTags(
        camera_id=camera_id, timestamp_s=sc.camera_timestamp(camera_id, t_s), detections=tuple(dets)
    )


def fixed_episode(sc: Scene, n_frames: int, seed: int, t0_s: float = 0.0) -> list[FrameTags]:
    rng = np.random.default_rng(seed)
    cal = calibration("fixed")
    return [detect_frame(sc, "fixed", np.eye(4), t0_s + 0.2 * k, rng, cal) for k in range(n_frames)]


def ee_path(speed_m_s: float, height_m: float = 0.45) -> Callable[[Array], Array]:
    """T_base_ee(t) (N, 4, 4): the ee, pointing down 0.45 m over the tags, on a circle of
    radius 0.06 m at ``speed_m_s`` with a slow yaw, so position and rotation both change."""
    radius = 0.06

    def path(t: Array) -> Array:
        t = np.asarray(t, float).reshape(-1)
        w = speed_m_s / radius if speed_m_s > 0 else 0.0
        out = np.tile(np.eye(4), (t.size, 1, 1))
        for i, ti in enumerate(t):
            yaw = 0.15 * np.sin(0.7 * ti) if speed_m_s > 0 else 0.0
            out[i, :3, :3] = rvec_to_R([0, 0, yaw]) @ R_BASE_EE_DOWN
            circle = np.array([radius * np.cos(w * ti) - 0.05, radius * np.sin(w * ti), height_m])
            out[i, :3, 3] = TAG_CENTRE + circle
        return out

    return path


def wrist_episode(
    sc: Scene,
    times_s: Array,
    seed: int,
    speed_m_s: float,
    state_hz: float = 200.0,
    *,
    camera_id: str = "wrist",
    height_m: float = 0.45,
    sizes: dict[int, float] | None = None,
) -> tuple[list[FrameTags], RobotTrajectory]:
    """Frames of ``camera_id`` exposed at robot times ``times_s`` (stamped by the camera's
    clock) while the ee moves on :func:`ee_path`, and the FK states."""
    path = ee_path(speed_m_s, height_m)
    rng = np.random.default_rng(seed)
    cal = calibration(camera_id)
    frames = [
        detect_frame(sc, camera_id, path(np.array([t]))[0], float(t), rng, cal, sizes)
        for t in times_s
    ]
    ts = np.arange(times_s[0] - 0.3, times_s[-1] + 0.3, 1.0 / state_hz)
    return frames, RobotTrajectory(times_s=ts, T_base_ee=path(ts))
