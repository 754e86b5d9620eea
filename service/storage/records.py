"""What repositories return: frozen values, never ORM rows (they do not outlive the session)."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from service.calibration.model import CameraCalibration, TagReference


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraRecord:
    camera_id: str
    serial: str
    role: str
    parent: str
    width: int
    height: int
    model: str
    in_config: bool = True


@dataclass(frozen=True, slots=True, kw_only=True)
class RigRecord:
    id: str
    robot_adapter: str
    cameras: tuple[CameraRecord, ...]
    in_config: bool = True

    def camera(self, camera_id: str) -> CameraRecord | None:
        return next((c for c in self.cameras if c.camera_id == camera_id), None)


@dataclass(frozen=True, slots=True, kw_only=True)
class VersionRecord:
    """A calibration version (API.md): immutable apart from its status and their times."""

    id: int
    rig_id: str
    created_at: datetime
    source: str
    status: str
    activated_at: datetime | None
    superseded_at: datetime | None
    parent_id: int | None
    cameras: tuple[CameraCalibration, ...]
    tag_references: tuple[TagReference, ...]
    validation: dict[str, Any] | None = field(default=None)
    note: str | None = None

    def camera(self, camera_id: str) -> CameraCalibration | None:
        return next((c for c in self.cameras if c.camera_id == camera_id), None)


@dataclass(frozen=True, slots=True, kw_only=True)
class MetricRecord:
    camera_id: str
    kind: str
    value: float | None
    unit: str
    threshold: float | None
    flagged: bool
    n_samples: int
    detail: dict[str, Any]


@dataclass(frozen=True, slots=True, kw_only=True)
class EpisodeRecord:
    pk: int
    rig_id: str
    episode_id: str
    started_at: float
    ended_at: float | None
    status: str
    flagged: bool
    calibration_version: int | None
    gate: dict[str, Any] | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class EpisodeStart:
    """The answer to an episode start: the episode, and whether this call created it."""

    episode: EpisodeRecord
    created: bool
