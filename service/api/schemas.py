"""Request bodies (pydantic at the edge): what clients send, validated before any work.

Poses accept ``{"matrix"}`` or ``{"translation", "quaternion_xyzw"}`` (:class:`Pose`); a pose
that is not a rigid motion is a 422 ``invalid_pose``. Other numbers must be finite. Bodies are
strict: a number sent as a string (``"1.5"``), a bool for a number or a float for an integer
is a 422, not quietly converted. An instant in robot time (:data:`RobotTime`) lies in
``[MIN_ROBOT_TIME_S, MAX_ROBOT_TIME_S]``: from 0 (a clock since boot) to 1e11 s (year 5138 as
Unix time), so -1e300 or 1.7e308 is refused instead of stored.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field
from pydantic_core import PydanticCustomError

from service.calibration.model import ID_PATTERN
from service.config import Pose
from service.vision.camera import ModelName

MIN_ROBOT_TIME_S = 0.0
MAX_ROBOT_TIME_S = 1e11


def check_robot_time(t: float) -> float:
    """``t`` if it is a sane instant in robot time (see the module docstring)."""
    if not (math.isfinite(t) and MIN_ROBOT_TIME_S <= t <= MAX_ROBOT_TIME_S):
        raise PydanticCustomError(
            "robot_time",
            "a robot time is seconds from {lo} to {hi}; got {t}",
            {"lo": f"{MIN_ROBOT_TIME_S:g}", "hi": f"{MAX_ROBOT_TIME_S:g}", "t": f"{t:g}"},
        )
    return t


RobotTime = Annotated[float, AfterValidator(check_robot_time)]

EPISODE_ID_PATTERN = r"^[A-Za-z0-9._:-]{1,128}$"
#: Printable text without control characters (PostgreSQL refuses NUL in text and JSON).
_TEXT = r"^[^\x00-\x1f\x7f]*$"

CameraId = Annotated[str, Field(pattern=ID_PATTERN.pattern)]
EpisodeId = Annotated[str, Field(pattern=EPISODE_ID_PATTERN)]
Pixels = Annotated[int, Field(gt=0, le=100_000)]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class StrictPose(Pose):
    """:class:`Pose` whose numbers must be JSON numbers (a request body's pose)."""

    # NaN and infinity pass here so that Pose's own check calls them ``invalid_pose``
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class CameraCalibrationIn(_In):
    """API.md's camera calibration object."""

    camera_id: CameraId
    serial: Annotated[str, Field(max_length=128, pattern=_TEXT)] = ""
    width: Pixels
    height: Pixels
    model: ModelName
    K: Annotated[
        list[Annotated[list[float], Field(min_length=3, max_length=3)]],
        Field(min_length=3, max_length=3),
    ]
    dist: Annotated[list[float], Field(min_length=4, max_length=8)]
    rms_px: Annotated[float, Field(ge=0)] | None = None
    parent: Annotated[str, Field(pattern=ID_PATTERN.pattern)] | None = Field(
        default=None, description="base, ee, a link, or another camera's id; default: the config's"
    )
    T_parent_camera: StrictPose
    time_offset_s: Annotated[float, Field(ge=-3600, le=3600)] = 0.0


class TagReferenceIn(_In):
    tag_id: Annotated[int, Field(ge=0, le=1_000_000)]
    camera_id: CameraId | None = None
    T_base_tag: StrictPose
    n_frames: Annotated[int, Field(ge=0, le=1_000_000_000)] = 0


class CalibrationImport(_In):
    """A version to import: its cameras, and optionally the tag references it knows."""

    cameras: Annotated[list[CameraCalibrationIn], Field(min_length=1, max_length=64)]
    tag_references: Annotated[list[TagReferenceIn], Field(max_length=10_000)] = []
    note: Annotated[str, Field(max_length=2000, pattern=_TEXT)] | None = None


class EpisodeStartIn(_In):
    episode_id: EpisodeId
    started_at: RobotTime = Field(description="robot time, float seconds")


class EpisodeEndIn(_In):
    ended_at: RobotTime = Field(description="robot time, float seconds")
