"""Rendered AprilTags: a 60 mm tag at 1 m gives an IPPE_SQUARE pose within a millimetre."""

from __future__ import annotations

import numpy as np
from sim_helpers import tag_scene

from service.geometry import invert, make_T, rvec_to_R
from service.sim import render_frame, tag_corners_px
from service.vision.apriltag import DetectorConfig, detect_corners, refine_corners, tag_pose
from service.vision.camera import CameraModel


def _tag_views(
    model: CameraModel, rng: np.random.Generator, n: int, depth_m: float
) -> list[np.ndarray]:
    """T_base_cam for a tag at the base origin seen at ``depth_m``, anywhere in the central
    600 x 320 px of the image, tilted up to 30 degrees with any roll."""
    out = []
    for _ in range(n):
        px = np.array([model.cx + rng.uniform(-300, 300), model.cy + rng.uniform(-160, 160)])
        ray = np.append(model.normalize(px[None])[0], 1.0)
        axis = rng.normal(size=3)
        axis[2] = 0.0
        tilt = rng.uniform(0, np.deg2rad(30)) * axis / np.linalg.norm(axis)
        # the tag faces the camera: its z (out of the print) points back along -z of the camera
        R = (
            rvec_to_R(tilt)
            @ rvec_to_R([np.pi, 0, 0])
            @ rvec_to_R([0, 0, rng.uniform(-np.pi, np.pi)])
        )
        T_cam_tag = make_T(R, ray * depth_m)
        out.append(invert(T_cam_tag))
    return out


def test_tag_at_one_metre_pose_within_a_millimetre(model: CameraModel) -> None:
    rng = np.random.default_rng(11)
    eye = np.eye(4)
    raw_mm, refined_mm, corner_px = [], [], []
    for T_base_cam in _tag_views(model, rng, 8, 1.0):
        scene = tag_scene(model, T_base_cam)
        img = render_frame(scene, "cam", eye, 0.0, rng)
        truth = tag_corners_px(scene, "cam", eye, 0.0)[7]
        found = [t for t in detect_corners(img, DetectorConfig(quad_decimate=1.0)) if t.tag_id == 7]
        assert len(found) == 1
        raw = found[0].corners_px
        refined = refine_corners(img, raw, model)
        assert refined is not None
        corner_px += list(np.linalg.norm(refined - truth, axis=1))
        t_true = invert(T_base_cam)[:3, 3]
        for corners, sink in ((raw, raw_mm), (refined, refined_mm)):
            pose = tag_pose(corners, 0.06, model)
            assert pose is not None
            sink.append(1e3 * float(np.linalg.norm(pose[0][:3, 3] - t_true)))
    # Research anchor (pinhole, 53 px tag): pupil -0.5 px corners 0.43 mm median, 1.9 mm p95.
    assert np.median(raw_mm) < 1.5, raw_mm
    assert np.median(refined_mm) < 1.0, refined_mm
    assert np.median(corner_px) < 0.1, np.median(corner_px)
