"""Configuration: the pydantic models of API.md's config file and its loader.

Settings load once, at the composition root (:mod:`service.daemon`), and are passed down.
"""

from service.config.loader import DATABASE_URL_ENV, load_settings, parse_settings
from service.config.models import (
    MAX_SQUARE_LENGTH_M,
    AlertSinkConfig,
    AuthConfig,
    BoardConfig,
    CameraConfig,
    EeTagConfig,
    FixedTagsConfig,
    GateConfig,
    IngestConfig,
    LedRegionConfig,
    MonitoringConfig,
    NominalCamera,
    RecalibrationConfig,
    RigConfig,
    RobotConfig,
    Role,
    Settings,
    Thresholds,
    TokenConfig,
)
from service.config.nominal import nominal_cameras, nominal_tag_references
from service.config.pose import INVALID_POSE, Pose, pose_json

__all__ = [
    "DATABASE_URL_ENV",
    "INVALID_POSE",
    "MAX_SQUARE_LENGTH_M",
    "AlertSinkConfig",
    "AuthConfig",
    "BoardConfig",
    "CameraConfig",
    "EeTagConfig",
    "FixedTagsConfig",
    "GateConfig",
    "IngestConfig",
    "LedRegionConfig",
    "MonitoringConfig",
    "NominalCamera",
    "Pose",
    "RecalibrationConfig",
    "RigConfig",
    "RobotConfig",
    "Role",
    "Settings",
    "Thresholds",
    "TokenConfig",
    "load_settings",
    "nominal_cameras",
    "nominal_tag_references",
    "parse_settings",
    "pose_json",
]
