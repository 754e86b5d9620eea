"""The pipeline detects each camera with the settings of its own ``detection`` config.

Rendered 16 px tags (bench/small_tags.py) seen by a fixed camera with a reference for its tag,
through ``Pipeline._detect``, what every detection thread runs on a frame.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from bench import small_tags
from service.calibration.model import PARENT_BASE, CameraCalibration, TagReference
from service.config import Settings
from service.daemon.pipeline import Pipeline
from service.vision.apriltag import tag_pose

N = 12


def _settings(camera_detection: dict[str, Any] | None) -> Settings:
    cam: dict[str, Any] = {
        "id": "c",
        "role": "fixed",
        "width": small_tags.W,
        "height": small_tags.H,
    }
    if camera_detection is not None:
        cam["detection"] = camera_detection
    return Settings.model_validate(
        {
            "database_url": "sqlite:///:memory:",
            "rigs": [
                {
                    "id": "r",
                    "robot": {"adapter": "none"},
                    "cameras": [cam],
                    "fixed_tags": {"size": small_tags.SIZE_M, "ids": [small_tags.TAG_ID]},
                }
            ],
        }
    )


def _found(camera_detection: dict[str, Any] | None, frames: list[small_tags.Frame]) -> int:
    s = _settings(camera_detection)
    # detection needs none of the database, spool or analyser
    pipe = Pipeline(settings=s, db=cast(Any, None), spool=cast(Any, None), analyzer=cast(Any, None))
    rig = s.rigs[0]
    cam = small_tags.camera()
    cal = CameraCalibration(
        camera_id="c", serial="", intrinsics=cam, parent=PARENT_BASE, T_parent_camera=np.eye(4)
    )
    found = 0
    for img, truth, _ in frames:
        # the camera's reference for its tag, from the tag's true corners
        pose = tag_pose(truth, small_tags.SIZE_M, cam)
        assert pose is not None
        ref = TagReference(tag_id=small_tags.TAG_ID, camera_id="c", T_base_tag=pose[0])
        dets = pipe._detect(img, rig, cal, [ref], None)
        found += any(
            d.tag_id == small_tags.TAG_ID
            and np.max(np.linalg.norm(d.corners_px - truth, axis=1)) < 2.0
            for d in dets
        )
    return found


def test_each_camera_gets_the_settings_of_its_detection_config() -> None:
    frames = small_tags.frames(16.0, N)
    auto = _found(None, frames)
    fixed_d2 = _found({"decimate": 2, "refine_edges": True}, frames)
    assert auto >= 0.75 * N  # measured: 10 of 12
    assert fixed_d2 <= 0.4 * N  # measured: 2 of 12
