"""Rendered calibration data from the simulator, shared by the calibration tests and benches.

Cameras are the tabletop rig's three lenses at 640x360 (a half-resolution stream), so one
view renders and detects in a few milliseconds. Board poses are drawn in the camera frame
(distance, lateral offset, tilt up to ``max_tilt_deg``, roll) with every corner in view; the
robot poses follow from the true hand-eye transform. The robot reports its poses exactly
unless ``robot_noise`` = (mm, deg) per axis is given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.geometry import invert, make_T, rvec_to_R
from service.sim import Scene, SimBoard, SimCamera, board_corners_px, render_frame
from service.sim.scenarios import TABLETOP_BOARD, overhead_model, side_model, wrist_model
from service.vision.camera import CameraModel
from service.vision.charuco import CharucoDetection, detect_charuco
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]
SPEC: CharucoSpec = TABLETOP_BOARD
WIDTH, HEIGHT = 640, 360


#: A large board for the intrinsics captures: 12x8 squares of 45 mm (54 x 36 cm), 77 inner
#: corners, 4x4 markers so their cells stay >= 4 px wide at the far views (1.2 m at 914 px).
INTRINSICS_SPEC = CharucoSpec(
    squares_x=12,
    squares_y=8,
    square_length_m=0.045,
    marker_length_m=0.034,
    dictionary="DICT_4X4_100",
)

#: A denser board: 12x8 squares of 25 mm, 77 inner corners.
DENSE_SPEC = CharucoSpec(
    squares_x=12,
    squares_y=8,
    square_length_m=0.025,
    marker_length_m=0.0185,
    dictionary="DICT_5X5_100",
)


def camera_model(model: str, size: tuple[int, int] = (WIDTH, HEIGHT)) -> CameraModel:
    base = {"pinhole": wrist_model, "rational": overhead_model, "fisheye": side_model}[model]()
    return base.scaled(*size)


def board_poses_in_camera(
    cam: CameraModel,
    rng: np.random.Generator,
    n: int,
    *,
    spec: CharucoSpec = SPEC,
    distance_m: tuple[float, float] | None = None,
    max_tilt_deg: float = 40.0,
    max_roll_deg: float = 60.0,
    spread: float = 0.6,
    margin_px: float = 4.0,
) -> list[Array]:
    """``n`` poses T_camera_board with the whole board in the image (spread: how far off centre).

    The default distances keep the markers' cells at least ~3 px wide: (0.25, 0.45) m at the
    wrist lens's 455 px focal length, scaled by focal length for the others.
    """
    if distance_m is None:
        k = cam.fx / 455.0 * spec.square_length_m / 0.0345
        distance_m = (0.25 * k, 0.45 * k)
    obj = spec.corners_board()
    centre_b = obj.mean(axis=0)
    w_m, h_m = spec.size_m()
    outline = np.array([[0, 0, 0], [w_m, 0, 0], [w_m, h_m, 0], [0, h_m, 0.0]])
    out: list[Array] = []
    while len(out) < n:
        d = rng.uniform(*distance_m)
        # aim at a random image point, spread over the image
        W, H = cam.width, cam.height
        u = W / 2 + rng.uniform(-1, 1) * spread * W / 2
        v = H / 2 + rng.uniform(-1, 1) * spread * H / 2
        ray = np.append(cam.normalize(np.array([[u, v]]))[0], 1.0)
        centre_c = ray / np.linalg.norm(ray) * d
        axis_ang = rng.uniform(0, 2 * np.pi)
        tilt = np.radians(rng.uniform(0, max_tilt_deg))
        R = rvec_to_R(tilt * np.array([np.cos(axis_ang), np.sin(axis_ang), 0.0])) @ rvec_to_R(
            [0, 0, np.radians(rng.uniform(-max_roll_deg, max_roll_deg))]
        )
        T = make_T(R, centre_c - R @ centre_b)
        px = cam.project(np.vstack([obj, outline]) @ R.T + T[:3, 3])
        if not np.all(np.isfinite(px)):
            continue
        if np.any(px < margin_px) or np.any(px[:, 0] > W - 1 - margin_px):
            continue
        if np.any(px[:, 1] > H - 1 - margin_px):
            continue
        out.append(T)
    return out


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Views:
    """Rendered views: images, their robot poses (as reported), and the truth."""

    scene: Scene
    camera: CameraModel
    camera_id: str
    T_base_ee: list[Array]
    T_base_ee_true: list[Array]
    images: list[NDArray[np.uint8]]
    spec: CharucoSpec
    X_true: Array  # T_ee_camera (eye-in-hand) or T_base_camera (eye-to-hand)
    Z_true: Array  # T_base_board (eye-in-hand) or T_ee_board (eye-to-hand)

    def detections(self, noise_px: float = 0.0, seed: int = 0) -> list[CharucoDetection]:
        """Detections of the rendered images, plus iid Gaussian noise of ``noise_px`` per axis
        (the renderer's corners are ~0.05 px good; real ones are several times worse)."""
        dets = [detect_charuco(im, self.spec) for im in self.images]
        if noise_px <= 0:
            return dets
        rng = np.random.default_rng([seed, 77])
        return [
            CharucoDetection(
                ids=d.ids,
                corners_px=d.corners_px + rng.normal(size=d.corners_px.shape) * noise_px,
                n_markers=d.n_markers,
                image_size=d.image_size,
            )
            for d in dets
        ]

    def truth_px(self, i: int) -> tuple[NDArray[np.int64], Array]:
        return board_corners_px(self.scene, self.camera_id, self.T_base_ee_true[i], 0.0)


def _robot_noise(rng: np.random.Generator, T: Array, noise: tuple[float, float] | None) -> Array:
    if noise is None:
        return T
    mm, deg = noise
    out = T @ make_T(rvec_to_R(rng.normal(size=3) * np.radians(deg)), np.zeros(3))
    out[:3, 3] += rng.normal(size=3) * mm / 1000.0
    return out


def random_X(rng: np.random.Generator) -> Array:
    """A hand-eye transform: random rotation, up to 10 cm off the flange."""
    R = rvec_to_R(rng.normal(size=3))
    return make_T(R, [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.02, 0.12)])


def render_setup(
    setup: str,
    seed: int,
    *,
    n_poses: int = 15,
    model: str = "pinhole",
    robot_noise: tuple[float, float] | None = None,
    X: Array | None = None,
    Z: Array | None = None,
    spec: CharucoSpec = SPEC,
    size: tuple[int, int] = (WIDTH, HEIGHT),
    intrinsics_capture: bool = False,
    **pose_kw: object,
) -> Views:
    """Eye-in-hand (camera on ee, board on the table) or eye-to-hand (camera fixed, board on ee).

    ``intrinsics_capture``: the board poses are ``intrinsics_poses`` (20 views) instead of
    random ones.
    """
    rng = np.random.default_rng([seed, 4])
    cam = camera_model(model, size)
    X_true = random_X(rng) if X is None else X
    if intrinsics_capture:
        T_cbs = intrinsics_poses(cam, rng, spec=spec)
    else:
        T_cbs = board_poses_in_camera(cam, rng, n_poses, spec=spec, **pose_kw)  # type: ignore[arg-type]
    if setup == "eye-to-hand":
        T_base_cam = X_true
        Z_true = random_X(rng) if Z is None else Z  # T_ee_board
        T_bees = [T_base_cam @ Tcb @ invert(Z_true) for Tcb in T_cbs]
        scene = Scene(
            cameras=(
                SimCamera(camera_id="cam", model=cam, parent="base", T_parent_camera=T_base_cam),
            ),
            board=SimBoard(spec=spec, parent="ee", T_parent_board=Z_true),
            table_z_m=None,
            texture_seed=seed,
        )
    else:
        Z_true = (
            make_T(
                rvec_to_R([np.pi, 0.0, rng.uniform(-np.pi, np.pi)]),
                [0.45, rng.uniform(-0.1, 0.1), 0.0],
            )
            if Z is None
            else Z
        )
        T_bees = [Z_true @ invert(Tcb) @ invert(X_true) for Tcb in T_cbs]
        scene = Scene(
            cameras=(SimCamera(camera_id="cam", model=cam, parent="ee", T_parent_camera=X_true),),
            board=SimBoard(spec=spec, parent="base", T_parent_board=Z_true),
            table_z_m=None,
            texture_seed=seed,
        )
    images = [
        render_frame(scene, "cam", T, 0.0, np.random.default_rng([seed, 5, i]))
        for i, T in enumerate(T_bees)
    ]
    nrng = np.random.default_rng([seed, 6])
    reported = [_robot_noise(nrng, T, robot_noise) for T in T_bees]
    return Views(
        scene=scene,
        spec=spec,
        camera=cam,
        camera_id="cam",
        T_base_ee=reported,
        T_base_ee_true=T_bees,
        images=images,
        X_true=X_true,
        Z_true=Z_true,
    )


def _fits(cam: CameraModel, pts_c: Array, margin_px: float) -> bool:
    if np.any(pts_c[:, 2] <= 1e-6):
        return False
    px = cam.project(pts_c)
    if not np.all(np.isfinite(px)):
        return False
    W, H = cam.width, cam.height
    return bool(
        np.all(px >= margin_px)
        and np.all(px[:, 0] <= W - 1 - margin_px)
        and np.all(px[:, 1] <= H - 1 - margin_px)
    )


def intrinsics_poses(
    cam: CameraModel,
    rng: np.random.Generator,
    *,
    spec: CharucoSpec,
    margin_px: float = 6.0,
    fractions: tuple[float, float, float] = (0.8, 0.6, 0.45),
    tilts_deg: tuple[float, float, float] = (45.0, 35.0, 30.0),
) -> list[Array]:
    """20 poses T_camera_board for an intrinsics capture, after mrcal's and the seeds' advice.

    Three distances (the board spanning about 80 %, 60 % and 45 % of the image width), tilts of
    30-45 degrees about both image axes (and diagonals), and aim points that push the board into
    the image's corners and edges as far as it fits whole, plus the centre:
    close-ups, 6: centre, tilted left/right/up/down and about both diagonals;
    middle, 9: the four corners, the four edge midpoints, the centre;
    far, 5: the four corners and the centre.
    Tilts are relative to the line of sight to the board's centre. Each view adds a random roll
    of up to 20 degrees and jitters its tilt by a few degrees.
    """
    obj = spec.corners_board()
    w_m, h_m = spec.size_m()
    centre_b = np.array([w_m / 2, h_m / 2, 0.0])
    outline = np.array([[0, 0, 0], [w_m, 0, 0], [w_m, h_m, 0], [0, h_m, 0.0]])
    pts_b = np.vstack([obj, outline])
    W, H = cam.width, cam.height
    diag = np.sqrt(0.5)
    axes = [(0, 1), (0, -1), (1, 0), (-1, 0), (diag, diag), (diag, -diag), (-diag, diag)]
    corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    edges = [(0, -1), (1, 0), (0, 1), (-1, 0)]
    plan: list[tuple[float, tuple[float, float], tuple[float, float], float]] = []
    # (width fraction, aim direction in [-1, 1]^2, tilt axis, tilt deg)
    for k, ax in enumerate([(0.0, 0.0), *axes[:5]]):
        plan.append((fractions[0], (0.0, 0.0), ax if k else axes[5], tilts_deg[0]))
    for k, aim in enumerate([*corners, *edges, (0.0, 0.0)]):
        plan.append((fractions[1], aim, axes[k % 7], tilts_deg[1]))
    for k, aim in enumerate([*corners, (0.0, 0.0)]):
        plan.append((fractions[2], aim, axes[(k + 3) % 7], tilts_deg[2]))
    out: list[Array] = []
    for frac, aim, ax, tilt_deg in plan:
        d = cam.fx * w_m / (frac * W)
        a = np.array(ax, dtype=np.float64)
        a /= np.linalg.norm(a)
        tilt = np.radians(tilt_deg + rng.uniform(-3.0, 3.0))
        roll = np.radians(rng.uniform(-20.0, 20.0))
        R_tilt = rvec_to_R(tilt * np.array([a[0], a[1], 0.0])) @ rvec_to_R([0.0, 0.0, roll])
        placed = None
        for t in np.linspace(1.0, 0.0, 41):
            u = W / 2 + t * aim[0] * W / 2
            v = H / 2 + t * aim[1] * H / 2
            ray = np.append(cam.normalize(np.array([[u, v]]))[0], 1.0)
            ray /= np.linalg.norm(ray)
            # tilt relative to the line of sight: a board at a wide lens's rim that faced the
            # optical axis would be seen edge-on
            axis = np.cross([0.0, 0.0, 1.0], ray)
            s_ang = float(np.linalg.norm(axis))
            R_ray = (
                rvec_to_R(axis / s_ang * np.arcsin(min(s_ang, 1.0))) if s_ang > 1e-12 else np.eye(3)
            )
            R = R_ray @ R_tilt
            for dd in d * np.array([1.0, 1.1, 1.2, 1.35, 1.5, 1.7]):
                T = make_T(R, ray * dd - R @ centre_b)
                if _fits(cam, pts_b @ R.T + T[:3, 3], margin_px):
                    placed = T
                    break
            if placed is not None:
                break
        if placed is None:
            raise ValueError(f"no placement for width fraction {frac}, aim {aim}, tilt {ax}")
        out.append(placed)
    return out
