"""The configuration file of API.md as pydantic models (all distances in metres).

One file describes the service (database, spool, auth, alert sinks) and its rigs. The models
check what a single value can check (ranges, ids, the millimetre trap) and what one rig can
check (unique camera ids, tags the board does not hide); :mod:`service.config.loader` turns
their errors into :class:`~service.errors.InvalidConfig` naming the key, the value and why.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from service.calibration.model import ID_PATTERN, PARENT_BASE, PARENT_EE
from service.config.pose import Pose
from service.vision.camera import CameraModel, ModelName
from service.vision.detector_config import DEFAULT_MIN_TAG_PX
from service.vision.targets import APRILTAG_FAMILIES, ARUCO_DICTIONARIES, CharucoSpec, TagSpec

#: A square length above this is almost certainly millimetres typed where metres belong.
MAX_SQUARE_LENGTH_M = 0.5
#: A tag larger than this is millimetres too (a 0.06 m tag typed as 60).
MAX_TAG_SIZE_M = 2.0

Id = Annotated[str, Field(pattern=ID_PATTERN.pattern)]
Role = Literal["read", "ingest", "admin"]
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RobotConfig(_Model):
    """How Calwatch reaches the robot: the simulator, or the HTTP bridge of API.md."""

    adapter: Literal["sim", "http", "none"] = "sim"
    base_url: str | None = None
    timeout_s: float = Field(default=30.0, gt=0)
    #: The robot's forward-kinematics accuracy, 1 sigma per axis: it enters the rig solve (each
    #: pose gets a correction of this size) and so the reported 1-sigma of every mounting.
    fk_accuracy_mm: float = Field(default=0.1, gt=0, le=100.0)
    fk_accuracy_deg: float = Field(default=0.01, gt=0, le=10.0)

    @model_validator(mode="after")
    def _http_needs_url(self) -> RobotConfig:
        if self.adapter == "http" and not self.base_url:
            raise PydanticCustomError(
                "missing_base_url", "the http adapter needs base_url (e.g. http://127.0.0.1:9100)"
            )
        return self


class NominalCamera(_Model):
    """What a camera is expected to be before any calibration (the simulator and demo use it).

    ``hfov_deg``: horizontal field of view; ``T_parent_camera``: the mounting from the drawings.
    """

    hfov_deg: float = Field(default=70.0, gt=1.0, lt=179.0)
    T_parent_camera: Pose | None = None


class DetectionConfig(_Model):
    """AprilTag settings for a camera's tags (``detection:`` per rig, or per camera).

    ``decimate``: AprilTag's quad decimation, ``auto`` (per tag from its expected shortest side:
    2 then 1 for tags of 24 px or more, 1 for smaller ones) or a number from 1 (finds the
    smallest tags) to 8. ``refine_edges``: AprilTag's own edge refinement, ``auto`` (on when
    decimating, off at 1, where it loses small tags on real photos) or true/false.
    ``min_tag_px``: the smallest shortest side (px) a whole-frame search is set up for (one for
    a tag missing from its region, or with no expected size: a wrist camera's frame without a
    robot state near it, a tag with no reference or nominal pose); under 24 px those searches
    run at decimation 1, about 4.5x slower.
    """

    decimate: float | Literal["auto"] = "auto"
    refine_edges: bool | Literal["auto"] = "auto"
    min_tag_px: float = Field(default=DEFAULT_MIN_TAG_PX, gt=0, le=10000)

    @field_validator("decimate", mode="before")
    @classmethod
    def _decimate(cls, v: object) -> object:
        ok = v == "auto" or (isinstance(v, int | float) and not isinstance(v, bool) and 1 <= v <= 8)
        if not ok:
            raise PydanticCustomError(
                "bad_decimate",
                "decimate is auto or a number from 1 to 8 (1 finds the smallest tags, 2 is "
                "about 4x faster)",
            )
        return v

    @field_validator("refine_edges", mode="before")
    @classmethod
    def _refine_edges(cls, v: object) -> object:
        if v != "auto" and not isinstance(v, bool):
            raise PydanticCustomError("bad_refine_edges", "refine_edges is auto, true or false")
        return v


class CameraConfig(_Model):
    """One camera. ``role: wrist`` rides on ``ee`` (or on ``link``); ``role: fixed`` on ``base``."""

    id: Id
    serial: str = ""
    role: Literal["wrist", "fixed"]
    width: int = Field(gt=0, le=20000)
    height: int = Field(gt=0, le=20000)
    model: ModelName = "pinhole"
    link: Id | None = None
    parent: Id | None = None
    nominal: NominalCamera | None = None
    #: keys given here override the rig's ``detection`` for this camera
    detection: DetectionConfig | None = None

    @field_validator("serial", mode="before")
    @classmethod
    def _serial_as_text(cls, v: object) -> object:
        return str(v) if isinstance(v, int) else v

    @model_validator(mode="after")
    def _link_is_for_moving_cameras(self) -> CameraConfig:
        if self.link is not None and self.role != "wrist":
            raise PydanticCustomError(
                "link_on_fixed", "link is for a camera on a moving link; give it role: wrist"
            )
        return self

    @property
    def parent_frame(self) -> str:
        """``parent`` if given, else the link, else ``ee`` (wrist) or ``base`` (fixed)."""
        if self.parent is not None:
            return self.parent
        if self.link is not None:
            return self.link
        return PARENT_EE if self.role == "wrist" else PARENT_BASE

    def nominal_model(self) -> CameraModel:
        """Ideal intrinsics from the nominal field of view: centred, no distortion."""
        hfov = math.radians(self.nominal.hfov_deg if self.nominal else 70.0)
        f = (self.width / 2.0) / math.tan(hfov / 2.0)
        K = np.array(
            [[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]]
        )
        n = {"pinhole": 5, "rational": 8, "fisheye": 4}[self.model]
        return CameraModel(
            model=self.model, width=self.width, height=self.height, K=K, dist=np.zeros(n)
        )


class BoardConfig(_Model):
    """A ChArUco board; lengths in metres, measured on the print, not the nominal ones."""

    squares_x: int = Field(ge=2, le=100)
    squares_y: int = Field(ge=2, le=100)
    square_length: float = Field(gt=0)
    marker_length: float = Field(gt=0)
    dictionary: str = "DICT_6X6_250"
    legacy_pattern: bool = False

    @field_validator("square_length")
    @classmethod
    def _not_millimetres(cls, v: float) -> float:
        if v > MAX_SQUARE_LENGTH_M:
            raise PydanticCustomError(
                "looks_like_millimetres",
                "looks like millimetres: board lengths are in metres (a 34.5 mm square is 0.0345)",
            )
        return v

    @field_validator("dictionary")
    @classmethod
    def _known_dictionary(cls, v: str) -> str:
        if v not in ARUCO_DICTIONARIES and v not in APRILTAG_FAMILIES:
            raise PydanticCustomError(
                "unknown_dictionary",
                "unknown ArUco dictionary; use an OpenCV name such as DICT_6X6_250",
            )
        return v

    @model_validator(mode="after")
    def _marker_inside_square(self) -> BoardConfig:
        if self.marker_length >= self.square_length:
            raise PydanticCustomError(
                "marker_too_large", "marker_length must be smaller than square_length"
            )
        return self

    def spec(self) -> CharucoSpec:
        return CharucoSpec(
            squares_x=self.squares_x,
            squares_y=self.squares_y,
            square_length_m=self.square_length,
            marker_length_m=self.marker_length,
            dictionary=self.dictionary,
            legacy_pattern=self.legacy_pattern,
        )


def _tag_size(v: float) -> float:
    if v > MAX_TAG_SIZE_M:
        raise PydanticCustomError(
            "looks_like_millimetres",
            "looks like millimetres: tag sizes are in metres (a 60 mm tag is 0.060)",
        )
    return v


class FixedTagsConfig(_Model):
    """AprilTags fixed in the scene, seen by the cameras; ``size`` is the black border's edge."""

    family: str = "tag36h11"
    size: float = Field(gt=0)
    ids: list[Annotated[int, Field(ge=0)]] = Field(min_length=1)
    #: Where each tag was put (T_base_tag), for the simulator; the calibrations hold the references.
    nominal: dict[int, Pose] = Field(default_factory=dict)

    _size_in_metres = field_validator("size")(_tag_size)

    @model_validator(mode="after")
    def _nominal_of_known_tags(self) -> FixedTagsConfig:
        extra = sorted(set(self.nominal) - set(self.ids))
        if extra:
            raise PydanticCustomError(
                "unknown_tag", "nominal poses given for tags not in ids: {extra}", {"extra": extra}
            )
        return self

    @field_validator("family")
    @classmethod
    def _known_family(cls, v: str) -> str:
        if v not in APRILTAG_FAMILIES:
            raise PydanticCustomError(
                "unknown_family",
                f"unknown tag family; known: {', '.join(sorted(APRILTAG_FAMILIES))}",
            )
        return v

    @field_validator("ids")
    @classmethod
    def _unique(cls, v: list[int]) -> list[int]:
        if len(set(v)) != len(v):
            raise PydanticCustomError("duplicate_ids", "tag ids must be unique")
        return v

    def specs(self) -> list[TagSpec]:
        return [TagSpec(family=self.family, tag_id=i, size_m=self.size) for i in self.ids]


class EeTagConfig(_Model):
    """A tag on the end effector, for fixed cameras' live projection test."""

    id: int = Field(ge=0)
    size: float = Field(gt=0)
    family: str | None = None
    T_ee_tag: Pose

    _size_in_metres = field_validator("size")(_tag_size)


class Thresholds(_Model):
    fixed_tag_drift_mm: float = Field(default=2.0, gt=0)
    wrist_discrepancy_mm: float = Field(default=3.0, gt=0)
    wrist_window_episodes: int = Field(default=10, ge=1)
    temporal_offset_ms: float = Field(default=5.0, gt=0)
    reprojection_rms_px: float = Field(default=0.5, gt=0)
    ee_projection_px: float = Field(default=3.0, gt=0)
    resolve_after_episodes: int = Field(default=3, ge=1)


class LedRegionConfig(_Model):
    """Where a blinking LED appears in one camera's image: ``x, y, width, height`` in px."""

    x: int = Field(ge=0)
    y: int = Field(ge=0)
    width: int = Field(gt=0)
    height: int = Field(gt=0)


class MonitoringConfig(_Model):
    """``sample_hz``: frames per camera per second analysed (by timestamp).

    ``stale_after_s``: a camera that sent no frame for this long while an episode records is
    ``stale``. ``led_regions``: per camera id, the region where the sync LED blinks (episodes
    with blinks get ``temporal_skew_ms`` against ``led_reference_camera``, default the first).
    ``led_exposure_s``: the cameras' exposure time, which places a transition inside a frame.
    """

    sample_hz: float = Field(default=5.0, gt=0, le=1000)
    stale_after_s: float = Field(default=10.0, gt=0)
    led_regions: dict[str, LedRegionConfig] = Field(default_factory=dict)
    led_reference_camera: str | None = None
    led_exposure_s: float = Field(default=0.0, ge=0)


class RecalibrationConfig(_Model):
    poses: list[Pose] = Field(default_factory=list)
    holdout: int = Field(default=5, ge=0)
    settle_s: float = Field(default=0.5, ge=0)
    frames_per_pose: int = Field(default=3, ge=1)
    auto_on_drift: bool = False
    schedule_cron: str | None = None
    max_duration_s: float = Field(default=900.0, gt=0)
    auto_activate: bool = True
    #: an automatic run (drift, schedule) starts only while an operator armed the rig and no
    #: episode records; None (omitted): true for ``robot.adapter: http`` (a real arm), false
    #: for the simulator. A manual run never needs it.
    require_armed: bool | None = None

    @field_validator("schedule_cron")
    @classmethod
    def _five_fields(cls, v: str | None) -> str | None:
        if v is not None and len(v.split()) != 5:
            raise PydanticCustomError(
                "bad_cron", "schedule_cron needs 5 fields: minute hour day month weekday"
            )
        return v

    @model_validator(mode="after")
    def _holdout_leaves_poses(self) -> RecalibrationConfig:
        if self.poses and self.holdout >= len(self.poses):
            raise PydanticCustomError(
                "holdout_too_large",
                "holdout must leave poses to solve with (holdout < number of poses)",
            )
        return self


def requires_arm(recal: RecalibrationConfig, robot: RobotConfig) -> bool:
    """Whether automatic runs of a rig wait for an arm: ``require_armed``, or when omitted
    true for the ``http`` adapter (a real arm moves)."""
    if recal.require_armed is not None:
        return recal.require_armed
    return robot.adapter == "http"


class GateConfig(_Model):
    max_calibration_age_h: float = Field(default=168.0, gt=0)
    enforce: bool = False


class RigConfig(_Model):
    """One rig: its robot, cameras, targets, thresholds and recalibration plan."""

    id: Id
    robot: RobotConfig = Field(default_factory=RobotConfig)
    cameras: list[CameraConfig] = Field(min_length=1)
    board: BoardConfig | None = None
    fixed_tags: FixedTagsConfig | None = None
    ee_tag: EeTagConfig | None = None
    thresholds: Thresholds = Field(default_factory=Thresholds)
    monitoring: MonitoringConfig = Field(default_factory=MonitoringConfig)
    recalibration: RecalibrationConfig = Field(default_factory=RecalibrationConfig)
    gate: GateConfig = Field(default_factory=GateConfig)
    detection: DetectionConfig = Field(default_factory=DetectionConfig)

    @model_validator(mode="after")
    def _consistent(self) -> RigConfig:
        ids = [c.id for c in self.cameras]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise PydanticCustomError(
                "duplicate_camera", "camera ids must be unique in a rig: {dup}", {"dup": dup}
            )
        for c in self.cameras:
            if c.parent is not None and (c.parent == c.id or c.parent not in ids):
                raise PydanticCustomError(
                    "unknown_parent",
                    "camera {cam}: parent must be another camera of this rig",
                    {"cam": c.id},
                )
        if self.ee_tag and self.fixed_tags and self.ee_tag.id in self.fixed_tags.ids:
            raise PydanticCustomError(
                "ee_tag_is_fixed", "ee_tag.id is also one of fixed_tags.ids; tag ids must differ"
            )
        return self

    def camera(self, camera_id: str) -> CameraConfig | None:
        return next((c for c in self.cameras if c.id == camera_id), None)

    def detection_for(self, camera_id: str) -> DetectionConfig:
        """The rig's ``detection`` with the keys the camera's own ``detection`` gives."""
        cam = self.camera(camera_id)
        if cam is None or cam.detection is None:
            return self.detection
        own = cam.detection
        return self.detection.model_copy(update={k: getattr(own, k) for k in own.model_fields_set})

    @property
    def links(self) -> set[str]:
        return {c.link for c in self.cameras if c.link is not None}


class AlertSinkConfig(_Model):
    kind: Literal["slack", "webhook", "alertmanager", "log"]
    name: str | None = None
    url: str | None = None
    secret: str | None = None

    @model_validator(mode="after")
    def _needs(self) -> AlertSinkConfig:
        if self.kind != "log" and not self.url:
            raise PydanticCustomError("missing_url", "a {kind} sink needs url", {"kind": self.kind})
        if (
            self.kind == "webhook"
            and self.secret is not None
            and not self.secret.startswith("whsec_")
        ):
            raise PydanticCustomError(
                "bad_secret", "a webhook secret is whsec_ followed by base64 (Standard Webhooks)"
            )
        return self

    @property
    def sink_name(self) -> str:
        return self.name or self.kind


class TokenConfig(_Model):
    """A token's SHA-256 (hex); the token itself is never in the config."""

    name: str = Field(min_length=1)
    role: Role
    sha256: str

    @field_validator("sha256")
    @classmethod
    def _hex64(cls, v: str) -> str:
        v = v.strip().lower()
        if not _SHA256.match(v):
            raise PydanticCustomError(
                "bad_sha256",
                "sha256 must be 64 hex digits: the hash of the token (calwatch token new prints it)",
            )
        return v


class AuthConfig(_Model):
    tokens: list[TokenConfig] = Field(default_factory=list)


class MetricsConfig(_Model):
    public: bool = False


class StatusPageConfig(_Model):
    """The HTML status page at ``/``: open to anyone who reaches it when ``public``, else a read
    token (header, ``calwatch_token`` cookie, or ``?token=`` once, which sets the cookie);
    the page reloads itself every ``refresh_s``."""

    public: bool = False
    refresh_s: int = Field(default=10, ge=1, le=3600)


class IngestConfig(_Model):
    """Limits and resources of frame ingest (API.md's frames endpoint) and retention.

    ``max_body_bytes``: a larger frame request is refused (413) while it is read.
    ``max_json_body_bytes``: the same for every JSON request (robot states, imports, ...).
    ``max_upload_bytes``: the same for an intrinsics upload (all its images together).
    ``max_image_side_px``: a wider or taller image is refused (413) before it is decoded.
    ``min_free_bytes``: the spool refuses frames (507) when less space would be left.
    ``queue_size``: frames waiting for detection before 429; ``workers``: detection threads
    (default: the machine's cores). ``keep_flagged_images``: images of flagged episodes stay in
    the spool ``image_retention_days``; robot states and detections are deleted after
    ``retention_days`` (metrics and versions are kept).
    """

    max_body_bytes: int = Field(default=32 * 1024 * 1024, ge=1024)
    max_json_body_bytes: int = Field(default=16 * 1024 * 1024, ge=1024)
    max_upload_bytes: int = Field(default=512 * 1024 * 1024, ge=1024)
    max_image_side_px: int = Field(default=8192, ge=8)
    min_free_bytes: int = Field(default=64 * 1024 * 1024, ge=0)
    queue_size: int = Field(default=512, ge=1)
    workers: int | None = Field(default=None, ge=1, le=256)
    keep_flagged_images: bool = True
    image_retention_days: float = Field(default=7.0, gt=0)
    retention_days: float = Field(default=30.0, gt=0)


class Settings(_Model):
    """The whole configuration file."""

    database_url: str = "sqlite:///./calwatch.db"
    spool_dir: str = "./var/spool"
    rigs: list[RigConfig] = Field(default_factory=list)
    alerts: list[AlertSinkConfig] = Field(default_factory=list)
    auth: AuthConfig = Field(default_factory=AuthConfig)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    status_page: StatusPageConfig = Field(default_factory=StatusPageConfig)
    ingest: IngestConfig = Field(default_factory=IngestConfig)
    #: where operators reach this service; alerts link to it (status page, episodes)
    public_url: str = "http://127.0.0.1:8000"
    #: when set, every version of every rig is exported here (calwatch export's layout) and
    #: kept current on every activation
    export_dir: str | None = None

    @field_validator("public_url")
    @classmethod
    def _http_url(cls, v: str) -> str:
        if not (v.startswith(("http://", "https://")) and len(v) > len("https://")):
            raise PydanticCustomError(
                "bad_public_url", "public_url must be an http:// or https:// URL"
            )
        return v.rstrip("/")

    @field_validator("database_url")
    @classmethod
    def _supported_url(cls, v: str) -> str:
        if v.startswith("postgres://"):
            v = "postgresql+psycopg://" + v.removeprefix("postgres://")
        elif v.startswith("postgresql://"):
            v = "postgresql+psycopg://" + v.removeprefix("postgresql://")
        if not (v.startswith("sqlite:///") or v.startswith("postgresql+psycopg://")):
            raise PydanticCustomError(
                "unsupported_database",
                "database_url must be sqlite:///PATH or postgresql+psycopg://USER@HOST/DB",
            )
        return v

    @model_validator(mode="after")
    def _unique(self) -> Settings:
        ids = [r.id for r in self.rigs]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise PydanticCustomError(
                "duplicate_rig", "rig ids must be unique: {dup}", {"dup": dup}
            )
        names = [t.name for t in self.auth.tokens]
        if len(set(names)) != len(names):
            raise PydanticCustomError("duplicate_token", "token names must be unique")
        return self

    def rig(self, rig_id: str) -> RigConfig | None:
        return next((r for r in self.rigs if r.id == rig_id), None)
