"""The calibration values every layer passes around: one camera's calibration, tag references.

These are the pure-core form of API.md's "Calibration objects"; storage keeps them as JSON and
the API renders them, but the numbers themselves live here as numpy arrays.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.geometry import GeometryError, validate_T
from service.vision.camera import CameraModel

Array = NDArray[np.float64]

ID_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
#: ``parent`` of a fixed camera and of a wrist camera; any other value names a camera or a link.
PARENT_BASE = "base"
PARENT_EE = "ee"


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraCalibration:
    """One camera: intrinsics, where it is mounted, and its clock offset.

    ``T_parent_camera`` (4, 4): the camera's pose in ``parent`` (``base`` for a fixed camera,
    ``ee`` for a wrist camera, a link name such as ``head``, or another camera's id).
    ``time_offset_s``: robot_time = camera_timestamp + time_offset_s.
    ``has_extrinsics``: False for an intrinsics-only camera (a file that gave no mounting, as
    hand-eye and stereo take): ``parent`` and ``T_parent_camera`` are then placeholders (base,
    identity) that :meth:`to_json` and the file writers leave out.
    """

    camera_id: str
    serial: str
    intrinsics: CameraModel
    parent: str
    T_parent_camera: Array = field(repr=False)
    rms_px: float | None = None
    time_offset_s: float = 0.0
    has_extrinsics: bool = True

    def __post_init__(self) -> None:
        if not ID_PATTERN.match(self.camera_id):
            raise ValueError(f"camera_id {self.camera_id!r} must match {ID_PATTERN.pattern}")
        try:
            T = validate_T(self.T_parent_camera)
        except GeometryError as e:
            raise ValueError(f"T_parent_camera of {self.camera_id}: {e}") from None
        object.__setattr__(self, "T_parent_camera", T)
        if not np.isfinite(self.time_offset_s):
            raise ValueError("time_offset_s must be finite")

    def to_json(self) -> dict[str, Any]:
        """API.md's camera calibration object (pose as a matrix only; the API adds quaternions).

        An intrinsics-only camera has no ``parent`` and ``T_parent_camera`` keys.
        """
        m = self.intrinsics
        out: dict[str, Any] = {
            "camera_id": self.camera_id,
            "serial": self.serial,
            "width": m.width,
            "height": m.height,
            "model": m.model,
            "K": m.K.tolist(),
            "dist": m.dist.tolist(),
            "rms_px": self.rms_px,
            "parent": self.parent,
            "T_parent_camera": {"matrix": self.T_parent_camera.tolist()},
            "time_offset_s": self.time_offset_s,
        }
        if not self.has_extrinsics:
            del out["parent"], out["T_parent_camera"]
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CameraCalibration:
        """Inverse of :meth:`to_json` (the pose must already be a ``{"matrix": ...}``)."""
        pose = d.get("T_parent_camera")
        intr = CameraModel(
            model=d["model"],
            width=int(d["width"]),
            height=int(d["height"]),
            K=np.asarray(d["K"], dtype=np.float64),
            dist=np.asarray(d["dist"], dtype=np.float64),
        )
        return cls(
            camera_id=d["camera_id"],
            serial=str(d.get("serial", "")),
            intrinsics=intr,
            parent=d.get("parent", PARENT_BASE),
            T_parent_camera=(
                np.eye(4) if pose is None else np.asarray(pose["matrix"], dtype=np.float64)
            ),
            rms_px=None if d.get("rms_px") is None else float(d["rms_px"]),
            time_offset_s=float(d.get("time_offset_s", 0.0)),
            has_extrinsics=pose is not None,
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class TagReference:
    """Where a fixed tag is in the base frame.

    With a ``camera_id``: the tag as that camera saw it through its calibration (what the
    fixed-camera drift monitor compares against). With ``camera_id=None``: the rig-wide position
    (what the wrist monitor uses).
    """

    tag_id: int
    camera_id: str | None
    T_base_tag: Array = field(repr=False)
    n_frames: int = 0

    def __post_init__(self) -> None:
        try:
            T = validate_T(self.T_base_tag)
        except GeometryError as e:
            raise ValueError(f"T_base_tag of tag {self.tag_id}: {e}") from None
        object.__setattr__(self, "T_base_tag", T)

    def to_json(self) -> dict[str, Any]:
        return {
            "tag_id": self.tag_id,
            "camera_id": self.camera_id,
            "T_base_tag": {"matrix": self.T_base_tag.tolist()},
            "n_frames": self.n_frames,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TagReference:
        return cls(
            tag_id=int(d["tag_id"]),
            camera_id=d.get("camera_id"),
            T_base_tag=np.asarray(d["T_base_tag"]["matrix"], dtype=np.float64),
            n_frames=int(d.get("n_frames", 0)),
        )
