"""Synthetic rigs: real images of real targets through real camera models, from known truth.

Public surface (what tests, benches and the demo import)::

    from service.sim import scenario, render_frame, board_corners_px, tag_corners_px
    sc = scenario("tabletop", seed=0)
    T_base_ee = sc.trajectory.pose(t_s)
    img = render_frame(sc.scene, "wrist", T_base_ee, t_s, np.random.default_rng(0))  # (H, W) uint8
    ids, px = board_corners_px(sc.scene, "wrist", T_base_ee, t_s)  # truth, pixel-centre convention

Scenes are frozen values (``Scene``, ``SimCamera``, ``SimBoard``, ``SimTag``, ``Imaging``);
faults are added with ``scene.with_perturbations(bump_camera(...), ...)``.
"""

from service.sim.perturb import (
    ClockOffset,
    FocalDrift,
    MountShift,
    Perturbation,
    TagKnock,
    bump_camera,
    slip_mount,
)
from service.sim.rays import RayMap, ray_map
from service.sim.render import render_frame, render_radiance
from service.sim.scenarios import (
    SCENARIOS,
    Scenario,
    head_stereo,
    scenario,
    tabletop,
    truth_document,
)
from service.sim.scene import Imaging, Scene, SimBoard, SimCamera, SimTag
from service.sim.trajectory import Trajectory, look_at, recalibration_poses, recording_motion
from service.sim.truth import T_camera_board, T_camera_tag, board_corners_px, tag_corners_px

__all__ = [
    "SCENARIOS",
    "ClockOffset",
    "FocalDrift",
    "Imaging",
    "MountShift",
    "Perturbation",
    "RayMap",
    "Scenario",
    "Scene",
    "SimBoard",
    "SimCamera",
    "SimTag",
    "T_camera_board",
    "T_camera_tag",
    "TagKnock",
    "Trajectory",
    "board_corners_px",
    "bump_camera",
    "head_stereo",
    "look_at",
    "ray_map",
    "recalibration_poses",
    "recording_motion",
    "render_frame",
    "render_radiance",
    "scenario",
    "slip_mount",
    "tabletop",
    "tag_corners_px",
    "truth_document",
]
