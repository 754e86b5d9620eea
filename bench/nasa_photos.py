"""The NASA Swarmathon photos through the daemon's own detection (bench and tests share it).

``shared/data/real/apriltag_nasa_swarmathon``: three 799x533 JPEGs with 47 reference tag36h11
detections (all id 0), produced upstream by libapriltag at ``quad_decimate`` 1 without edge
refinement. The photos come with no intrinsics and no tag size: like upstream's own pose test,
the camera is taken as a pinhole with fx = fy = 600 px centred in the image, and the tags as
0.16 m. Both only place each reference tag in 3-D for the daemon's reference-pose path; the
pixels where the tag is expected are the reference's own (to the PnP's reprojection error).

:func:`daemon_found` runs what a fixed camera's detection thread runs on a frame:
``decode_gray`` on the JPEG's bytes, then ``service.daemon.tag_detection.detect_frame_tags``
with the settings ``detection_settings`` builds from a rig config whose ``detection`` key is
the one given (the shipped defaults when none). The tag's reference pose (from its reference
corners) is the camera's reference for tag 0, so the detector gets the tag's expected place and
size, exactly as for a fixed camera with references. The daemon keeps one detection per tag id
and these photos show up to 25 tags of the same id, so each reference tag is one call, with that
tag as the camera's only reference; a call finds the tag when its detection's four corners all
lie within ``MATCH_PX`` of the reference's (as a set: upstream orders corners otherwise).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.calibration.model import PARENT_BASE, CameraCalibration, TagReference
from service.config.models import RigConfig
from service.daemon.images import decode_gray
from service.daemon.tag_detection import detect_frame_tags, detection_settings
from service.vision.apriltag import APRILTAG_PIXEL_OFFSET_PX, detect_corners, tag_pose
from service.vision.camera import CameraModel

NASA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"
NASA = NASA / "apriltag_nasa_swarmathon"
#: upstream's pose-test assumptions (README of the data set): not ground truth
FX_PX = 600.0
TAG_SIZE_M = 0.16
#: a detection within this of every reference corner is that reference's tag
MATCH_PX = 1.0
CAMERA_ID = "nasa"


def references(txt: Path) -> list[tuple[int, NDArray[np.float64]]]:
    """Each reference line as (tag id, (4, 2) corners in OpenCV's pixel convention)."""
    out = []
    for line in txt.read_text().splitlines():
        nums = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", line)]
        corners = np.array(nums[1:9]).reshape(4, 2) - APRILTAG_PIXEL_OFFSET_PX
        out.append((int(nums[0]), corners))
    return out


def photos() -> list[tuple[Path, list[tuple[int, NDArray[np.float64]]]]]:
    """The data set's JPEGs with their references, sorted by name (empty when absent)."""
    return [(jpg, references(jpg.with_suffix(".txt"))) for jpg in sorted(NASA.glob("*.jpg"))]


def camera(width: int, height: int) -> CameraModel:
    K = np.array([[FX_PX, 0.0, (width - 1) / 2], [0.0, FX_PX, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return CameraModel(model="pinhole", width=width, height=height, K=K, dist=np.zeros(5))


def rig(detection: dict[str, Any] | None = None, width: int = 799, height: int = 533) -> RigConfig:
    """A one-camera fixed rig that watches tag 0, with the given ``detection`` config key."""
    body: dict[str, Any] = {
        "id": "nasa",
        "robot": {"adapter": "none"},
        "cameras": [{"id": CAMERA_ID, "role": "fixed", "width": width, "height": height}],
        "fixed_tags": {"family": "tag36h11", "size": TAG_SIZE_M, "ids": [0]},
    }
    if detection is not None:
        body["detection"] = detection
    return RigConfig.model_validate(body)


def matches(corners_px: NDArray[np.float64], ref: NDArray[np.float64]) -> bool:
    """Every corner of ``corners_px`` (4, 2) within MATCH_PX of one of ``ref``'s (4, 2)."""
    d = np.linalg.norm(corners_px[:, None] - ref[None], axis=2)  # (4, 4)
    return bool(np.max(np.min(d, axis=1)) < MATCH_PX)


def daemon_found(detection: dict[str, Any] | None = None) -> tuple[int, int, list[float]]:
    """(reference tags found, reference tags, corner distances px of the found ones to theirs)."""
    found = total = 0
    dists: list[float] = []
    for jpg, refs in photos():
        gray = decode_gray(jpg.read_bytes())
        h, w = gray.shape
        cam = camera(w, h)
        r = rig(detection, w, h)
        settings = detection_settings(r, CAMERA_ID)
        cal = CameraCalibration(
            camera_id=CAMERA_ID,
            serial="",
            intrinsics=cam,
            parent=PARENT_BASE,
            T_parent_camera=np.eye(4),
        )
        for tag_id, ref in refs:
            total += 1
            pose = tag_pose(ref, TAG_SIZE_M, cam)
            if pose is None:
                continue
            tag_ref = TagReference(tag_id=tag_id, camera_id=CAMERA_ID, T_base_tag=pose[0])
            for d in detect_frame_tags(gray, r, cal, [tag_ref], None, settings):
                if d.tag_id == tag_id and matches(d.corners_px, ref):
                    found += 1
                    dd = np.linalg.norm(d.corners_px[:, None] - ref[None], axis=2)
                    dists.extend(np.min(dd, axis=1).tolist())
    return found, total, dists


def whole_frame_found(detection: dict[str, Any] | None = None) -> tuple[int, int]:
    """Reference tags among every decode of a whole-frame search with the daemon's settings for
    a tag of unknown size (``min_tag_px``): what a search with no expected place decodes."""
    found = total = 0
    for jpg, refs in photos():
        gray = decode_gray(jpg.read_bytes())
        h, w = gray.shape
        cfg = detection_settings(rig(detection, w, h), CAMERA_ID).whole_frame([None])
        got = detect_corners(gray, cfg)
        for tag_id, ref in refs:
            total += 1
            found += any(t.tag_id == tag_id and matches(t.corners_px, ref) for t in got)
    return found, total
