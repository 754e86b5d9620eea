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


#: The intrinsics board: 36x20 squares of 20 mm (72 x 40 cm, fits A1), 665 inner corners, 4x4
#: markers (360 of DICT_4X4_1000) of 15 mm. Small squares so that a close view fills the image
#: with corners (~370 per view at squares of 20-60 px) while showing at least half the board,
#: which the detection keeps (``MIN_CORNER_FRACTION``). Chosen from a Cramer-Rao sweep of 12x8 to
#: 40x24 boards (``bench/bench_intrinsics_design`` compares it with the old 12x8 capture): the
#: densest whose 20 views all place at a 30 degree tilt with squares >= 20 px.
INTRINSICS_SPEC = CharucoSpec(
    squares_x=36,
    squares_y=20,
    square_length_m=0.020,
    marker_length_m=0.015,
    dictionary="DICT_4X4_1000",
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


def with_noise(dets: list[CharucoDetection], noise_px: float, seed: int) -> list[CharucoDetection]:
    """``dets`` with iid Gaussian noise of ``noise_px`` per axis added to every corner (a real
    detector's level; the renderer's corners are ~0.05 px good). Same ``seed``, same noise."""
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
        return dets if noise_px <= 0 else with_noise(dets, noise_px, seed)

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


def detectable_corners(
    cam: CameraModel, spec: CharucoSpec, T_camera_board: Array, *, min_square_px: float = 20.0
) -> NDArray[np.bool_]:
    """(N,) which board corners a detector can find in a view: in front of the camera, at least
    one local square side inside the image (the markers beside a corner must be whole), and every
    neighbouring square side at least ``min_square_px`` long (4x4 markers of 0.75 squares stop
    decoding below ~20 px). Measured on renders of ``INTRINSICS_SPEC``: the detector finds
    0.94-1.05 times this count per view."""
    obj = spec.corners_board()
    R, t = T_camera_board[:3, :3], T_camera_board[:3, 3]
    pc = obj @ R.T + t
    if np.any(pc[:, 2] <= 1e-3):
        return np.zeros(len(obj), dtype=bool)
    s = spec.square_length_m
    steps = np.array(
        [[0.0, 0.0, 0.0], [s, 0.0, 0.0], [-s, 0.0, 0.0], [0.0, s, 0.0], [0.0, -s, 0.0]]
    )
    n = len(obj)
    allpx = cam.project((obj[None, :, :] + steps[:, None, :]).reshape(-1, 3) @ R.T + t)
    allpx = allpx.reshape(5, n, 2)
    px = allpx[0]
    side = np.min(np.linalg.norm(allpx[1:] - px[None], axis=2), axis=0)
    side = np.nan_to_num(side, nan=0.0)
    W, H = cam.width, cam.height
    ok = np.all(np.isfinite(px), axis=1) & (side >= min_square_px)
    px = np.nan_to_num(px, nan=-1e9)
    ok &= (px[:, 0] >= side) & (px[:, 0] <= W - 1 - side)
    ok &= (px[:, 1] >= side) & (px[:, 1] <= H - 1 - side)
    return np.asarray(ok)


def _place(
    cam: CameraModel,
    spec: CharucoSpec,
    R_board: Array,
    aim: tuple[int, int],
    reach: float,
    distances: Array,
    need: float,
    min_square_px: float,
) -> Array | None:
    """The closest pose with the board's rotation ``R_board`` relative to the line of sight
    through the aim point (``reach`` of the way from the centre to ``aim``, nearer the centre if
    need be) that shows ``need`` detectable corners; None if none does."""
    w_m, h_m = spec.size_m()
    centre_b = np.array([w_m / 2, h_m / 2, 0.0])
    W, H = cam.width, cam.height
    for k in np.linspace(1.0, 0.0, 6):
        u = W / 2 + k * reach * aim[0] * W / 2
        v = H / 2 + k * reach * aim[1] * H / 2
        ray = np.append(cam.normalize(np.array([[u, v]]))[0], 1.0)
        ray /= np.linalg.norm(ray)
        axis = np.cross([0.0, 0.0, 1.0], ray)
        s_ang = float(np.linalg.norm(axis))
        R_ray = rvec_to_R(axis / s_ang * np.arcsin(min(s_ang, 1.0))) if s_ang > 1e-12 else np.eye(3)
        R = R_ray @ R_board
        for d in distances:
            T = make_T(R, ray * d - R @ centre_b)
            if detectable_corners(cam, spec, T, min_square_px=min_square_px).sum() >= need:
                return T
    return None


def intrinsics_poses(
    cam: CameraModel,
    rng: np.random.Generator,
    *,
    spec: CharucoSpec,
    n_views: int = 20,
    tilt_deg: float = 30.0,
    min_fraction: float = 0.58,
    min_square_px: float = 20.0,
    reach: float = 1.0,
) -> list[Array]:
    """``n_views`` poses T_camera_board for an intrinsics capture: the board close enough to fill
    the image with corners.

    Each view is as close as it can be while ``min_fraction`` of the board's corners stay
    detectable (``detectable_corners``: inside the image, squares >= ``min_square_px``), so the
    board overfills the frame and its corners reach every image edge and corner. The board's
    centre is aimed at the image centre, the four corners and the four edge midpoints in turn
    (``reach`` of the way there; less if the view does not fit), and the board is tilted by
    ``tilt_deg`` (+-3; 5 degrees less at a time if the view does not fit) relative to the line
    of sight, with a roll of up to 20 degrees: the first view at each corner and edge recedes
    toward it (its far side's small squares reach into the image's corner), the others turn
    about eight directions 45 degrees apart (+-10). Why (``bench/bench_intrinsics_design``): a
    principal-point shift is nearly a rotation of each view; only the perspective within a
    view tells them apart, and a view spanning the whole image at a tilt carries the most of it.
    Against whole-board views at 45-80 % of the width (mrcal-style) this lowers the
    Cramer-Rao 1-sigma of cx from 0.7 to 0.11 px (pinhole, rational) and 0.33 to 0.05 px
    (fisheye).
    """
    w_m, _ = spec.size_m()
    W = cam.width
    aims = [(0, 0), (-1, -1), (1, -1), (1, 1), (-1, 1), (0, -1), (1, 0), (0, 1), (-1, 0)]
    # distances from well inside "board as wide as the image" to well beyond it
    distances = cam.fx * w_m / W * np.geomspace(0.4, 2.5, 40)
    need = min_fraction * spec.n_corners
    out: list[Array] = []
    for i in range(n_views):
        aim = aims[i % len(aims)]
        if i < len(aims) and aim != (0, 0):
            # the first pass at each corner and edge recedes toward it, so that the far side's
            # small squares reach into the image's corner (a close side's large squares keep
            # their corners a square's width from the rim)
            direction = np.arctan2(-aim[0], aim[1]) + np.radians(rng.uniform(-10.0, 10.0))
        else:
            direction = np.radians(45.0 * (i % 8) + rng.uniform(-10.0, 10.0))
        axis_t = np.array([np.cos(direction), np.sin(direction), 0.0])
        roll = rvec_to_R([0.0, 0.0, np.radians(rng.uniform(-20.0, 20.0))])
        tilt0 = tilt_deg + rng.uniform(-3.0, 3.0)
        placed = None
        for tilt in np.radians(np.arange(tilt0, -0.1, -5.0)):
            R_board = rvec_to_R(tilt * axis_t) @ roll
            placed = _place(cam, spec, R_board, aim, reach, distances, need, min_square_px)
            if placed is not None:
                break
        if placed is None:
            raise ValueError(f"no placement for view {i} (aim {aim})")
        out.append(placed)
    return out


def intrinsics_capture_poses(seed: int, model: str, size: tuple[int, int]) -> list[Array]:
    """The T_camera_board of ``render_setup("eye-to-hand", seed, model=model, size=size,
    spec=INTRINSICS_SPEC, intrinsics_capture=True)``, without rendering (same random draws)."""
    rng = np.random.default_rng([seed, 4])
    random_X(rng)
    return intrinsics_poses(camera_model(model, size), rng, spec=INTRINSICS_SPEC)


def synthetic_intrinsics_detections(
    seed: int,
    model: str,
    size: tuple[int, int],
    noise_px: float,
    *,
    lens: CameraModel | None = None,
) -> tuple[list[CharucoDetection], CameraModel]:
    """The detectable corners (``detectable_corners``) of ``intrinsics_capture_poses`` projected
    through the true camera (or ``lens``), plus iid Gaussian noise of ``noise_px`` per axis: the
    capture without the renderer and detector (for Cramer-Rao and many-seed checks)."""
    cam = lens if lens is not None else camera_model(model, size)
    obj = INTRINSICS_SPEC.corners_board()
    rng = np.random.default_rng([seed, 98])
    dets = []
    for T in intrinsics_capture_poses(seed, model, size):
        ok = detectable_corners(cam, INTRINSICS_SPEC, T)
        px = cam.project(obj[ok] @ T[:3, :3].T + T[:3, 3])
        dets.append(
            CharucoDetection(
                ids=np.flatnonzero(ok).astype(np.int32),
                corners_px=px + rng.normal(size=px.shape) * noise_px,
                n_markers=0,
                image_size=size,
            )
        )
    return dets, cam
