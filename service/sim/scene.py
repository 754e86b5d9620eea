"""A simulated rig: cameras, the ChArUco board, AprilTags, imaging settings and faults.

Frames: ``base`` (the robot base; the table top is its z = 0 plane), ``ee`` (the end effector,
or the hand holding the board in a rig without a robot), camera frames (OpenCV's), the board
frame (OpenCV's CharucoBoard frame) and tag frames (API.md's). A camera's ``parent`` is
``base`` (fixed), ``ee`` (wrist) or another camera's id (a stereo head). Every pose query takes
the end-effector pose and the robot time, because mounts, focal length and tags may drift.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import validate_T
from service.sim.perturb import ClockOffset, FocalDrift, MountShift, Perturbation, TagKnock
from service.vision.camera import CameraModel
from service.vision.targets import APRILTAG_FAMILIES, CharucoSpec

Array = NDArray[np.float64]
TargetParent = Literal["base", "ee"]


def _pose(T: ArrayLike, name: str) -> Array:
    try:
        return validate_T(T)
    except Exception as exc:  # GeometryError or a shape error: say which pose
        raise ValueError(f"{name} is not a valid 4x4 pose: {exc}") from exc


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class SimCamera:
    """One camera: its intrinsics and where it is mounted (``T_parent_camera``)."""

    camera_id: str
    model: CameraModel
    parent: str
    T_parent_camera: Array

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_parent_camera", _pose(self.T_parent_camera, "T_parent_camera"))
        if self.parent == self.camera_id:
            raise ValueError(f"camera {self.camera_id!r} cannot be its own parent")


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class SimBoard:
    """The ChArUco board, on the table (parent ``base``) or held by the end effector (``ee``)."""

    spec: CharucoSpec
    parent: TargetParent
    T_parent_board: Array
    margin_squares: int = 1

    def __post_init__(self) -> None:
        if self.parent not in ("base", "ee"):
            raise ValueError("board parent must be 'base' or 'ee'")
        object.__setattr__(self, "T_parent_board", _pose(self.T_parent_board, "T_parent_board"))


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class SimTag:
    """An AprilTag; ``size_m`` is the outer edge of its black border (a white quiet zone of two
    cells surrounds it). Fixed tags have parent ``base``; the optional end-effector tag ``ee``."""

    tag_id: int
    size_m: float
    parent: TargetParent
    T_parent_tag: Array
    family: str = "tag36h11"

    def __post_init__(self) -> None:
        if self.parent not in ("base", "ee"):
            raise ValueError("tag parent must be 'base' or 'ee'")
        if self.family not in APRILTAG_FAMILIES or self.size_m <= 0:
            raise ValueError("a tag needs a known family and a positive size")
        object.__setattr__(self, "T_parent_tag", _pose(self.T_parent_tag, "T_parent_tag"))


@dataclass(frozen=True, slots=True, kw_only=True)
class Imaging:
    """How light becomes 8-bit pixels. Defaults are a decent industrial camera in room light.

    Radiance (print reflectance 0..1, after optics blur ``blur_sigma_px`` and vignetting, which
    darkens the image corners by the fraction ``vignetting``) maps linearly to
    [``black_level_dn``, ``white_level_dn``]; noise is Gaussian with variance
    ``read_noise_dn**2 + shot_noise_gain * signal_dn``. ``exposure_s`` > 0 renders motion blur
    between the poses at exposure start and end. ``supersample`` renders targets at s x s samples
    per pixel (1 is accurate to a few hundredths of a pixel thanks to mip-mapping; 2 is finer).
    """

    blur_sigma_px: float = 0.6
    vignetting: float = 0.2
    black_level_dn: float = 20.0
    white_level_dn: float = 225.0
    read_noise_dn: float = 1.5
    shot_noise_gain: float = 0.03
    colour: bool = False
    supersample: int = 1
    exposure_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.black_level_dn < self.white_level_dn <= 255:
            raise ValueError("need 0 <= black_level_dn < white_level_dn <= 255")
        if self.blur_sigma_px < 0 or self.read_noise_dn < 0 or self.shot_noise_gain < 0:
            raise ValueError("blur and noise must be >= 0")
        if not 0 <= self.vignetting < 1:
            raise ValueError("vignetting must be in [0, 1)")
        if self.supersample not in (1, 2, 3, 4):
            raise ValueError("supersample must be 1, 2, 3 or 4")
        if self.exposure_s < 0:
            raise ValueError("exposure_s must be >= 0")


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Scene:
    """Everything the renderer needs except the robot's motion.

    table_z_m: height of a textured table plane in base (None: no table, rays see the backdrop).
    texture_seed: seeds the background textures (not the noise: that comes from the render rng).
    """

    cameras: tuple[SimCamera, ...]
    board: SimBoard | None = None
    tags: tuple[SimTag, ...] = ()
    imaging: Imaging = field(default_factory=Imaging)
    perturbations: tuple[Perturbation, ...] = ()
    table_z_m: float | None = 0.0
    texture_seed: int = 0

    def __post_init__(self) -> None:
        ids = [c.camera_id for c in self.cameras]
        if len(set(ids)) != len(ids):
            raise ValueError(f"camera ids must be unique, got {ids}")
        for c in self.cameras:
            if c.parent not in ("base", "ee") and c.parent not in ids:
                raise ValueError(f"camera {c.camera_id!r} has unknown parent {c.parent!r}")
        tag_ids = [t.tag_id for t in self.tags]
        if len(set(tag_ids)) != len(tag_ids):
            raise ValueError(f"tag ids must be unique, got {tag_ids}")
        self._check_acyclic()

    def _check_acyclic(self) -> None:
        by_id = {c.camera_id: c for c in self.cameras}
        for c in self.cameras:
            seen = {c.camera_id}
            p = c.parent
            while p in by_id:
                if p in seen:
                    raise ValueError(f"camera parents form a cycle through {p!r}")
                seen.add(p)
                p = by_id[p].parent

    def camera(self, camera_id: str) -> SimCamera:
        """The camera with this id (ValueError naming the known ids otherwise)."""
        for c in self.cameras:
            if c.camera_id == camera_id:
                return c
        raise ValueError(
            f"unknown camera {camera_id!r}; known: {[c.camera_id for c in self.cameras]}"
        )

    def with_perturbations(self, *perturbations: Perturbation) -> Scene:
        """A copy of this scene with more faults injected."""
        return Scene(
            cameras=self.cameras,
            board=self.board,
            tags=self.tags,
            imaging=self.imaging,
            perturbations=self.perturbations + tuple(perturbations),
            table_z_m=self.table_z_m,
            texture_seed=self.texture_seed,
        )

    def with_imaging(self, imaging: Imaging) -> Scene:
        """A copy of this scene with other imaging settings."""
        return Scene(
            cameras=self.cameras,
            board=self.board,
            tags=self.tags,
            imaging=imaging,
            perturbations=self.perturbations,
            table_z_m=self.table_z_m,
            texture_seed=self.texture_seed,
        )

    # --- truth at time t ------------------------------------------------------------------

    def T_parent_camera(self, camera_id: str, t_s: float) -> Array:
        """(4, 4) the camera's true mount at robot time ``t_s`` (mount shifts applied)."""
        T = self.camera(camera_id).T_parent_camera
        for p in self.perturbations:
            if isinstance(p, MountShift) and p.camera_id == camera_id:
                T = T @ p.delta(t_s)
        return T

    def T_base_camera(self, camera_id: str, T_base_ee: ArrayLike, t_s: float) -> Array:
        """(4, 4) the camera's true pose in base for end-effector pose ``T_base_ee``."""
        cam = self.camera(camera_id)
        T_pc = self.T_parent_camera(camera_id, t_s)
        if cam.parent == "base":
            return T_pc
        if cam.parent == "ee":
            return np.asarray(T_base_ee, dtype=np.float64) @ T_pc
        return self.T_base_camera(cam.parent, T_base_ee, t_s) @ T_pc

    def camera_model(self, camera_id: str, t_s: float) -> CameraModel:
        """The camera's true intrinsics at ``t_s`` (focal drift applied)."""
        model = self.camera(camera_id).model
        scale = 1.0
        for p in self.perturbations:
            if isinstance(p, FocalDrift) and p.camera_id == camera_id:
                scale *= p.scale_at(t_s)
        if scale == 1.0:
            return model
        K = model.K.copy()
        K[0, 0] *= scale
        K[0, 1] *= scale
        K[1, 1] *= scale
        return CameraModel(
            model=model.model, width=model.width, height=model.height, K=K, dist=model.dist
        )

    def clock_offset_s(self, camera_id: str, t_s: float) -> float:
        """How far the camera's clock runs behind the robot's at ``t_s``."""
        return sum(
            p.offset_at(t_s)
            for p in self.perturbations
            if isinstance(p, ClockOffset) and p.camera_id == camera_id
        )

    def camera_timestamp(self, camera_id: str, t_s: float) -> float:
        """The stamp the camera puts on a frame exposed at robot time ``t_s``."""
        return t_s - self.clock_offset_s(camera_id, t_s)

    def T_base_board(self, T_base_ee: ArrayLike) -> Array:
        """(4, 4) the board's pose in base (it moves with the end effector when parent is ee)."""
        if self.board is None:
            raise ValueError("this scene has no board")
        if self.board.parent == "ee":
            return np.asarray(T_base_ee, dtype=np.float64) @ self.board.T_parent_board
        return self.board.T_parent_board

    def tag(self, tag_id: int) -> SimTag:
        for t in self.tags:
            if t.tag_id == tag_id:
                return t
        raise ValueError(f"unknown tag {tag_id}; known: {[t.tag_id for t in self.tags]}")

    def T_base_tag(self, tag_id: int, T_base_ee: ArrayLike, t_s: float) -> Array:
        """(4, 4) the tag's true pose in base at ``t_s`` (knocks applied)."""
        tag = self.tag(tag_id)
        T = tag.T_parent_tag
        if tag.parent == "ee":
            T = np.asarray(T_base_ee, dtype=np.float64) @ T
        for p in self.perturbations:
            if isinstance(p, TagKnock) and p.tag_id == tag_id:
                T = T @ p.delta(t_s)
        return T
