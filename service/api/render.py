"""Records to JSON, in API.md's shapes (poses in both forms, service times as ISO 8601 UTC)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from service.calibration.model import CameraCalibration, TagReference
from service.config import pose_json
from service.storage import EpisodeRecord, MetricRecord, RigRecord, VersionRecord


def iso(dt: datetime | None) -> str | None:
    return None if dt is None else dt.isoformat().replace("+00:00", "Z")


def camera_json(c: CameraCalibration) -> dict[str, Any]:
    d = c.to_json()
    d["T_parent_camera"] = pose_json(c.T_parent_camera)
    return d


def tag_reference_json(t: TagReference) -> dict[str, Any]:
    d = t.to_json()
    d["T_base_tag"] = pose_json(t.T_base_tag)
    return d


def version_json(v: VersionRecord) -> dict[str, Any]:
    return {
        "id": v.id,
        "rig_id": v.rig_id,
        "created_at": iso(v.created_at),
        "source": v.source,
        "status": v.status,
        "activated_at": iso(v.activated_at),
        "superseded_at": iso(v.superseded_at),
        "parent_id": v.parent_id,
        "cameras": [camera_json(c) for c in v.cameras],
        "tag_references": [tag_reference_json(t) for t in v.tag_references],
        "validation": v.validation,
        "note": v.note,
    }


def rig_json(r: RigRecord, active_version: int | None) -> dict[str, Any]:
    return {
        "id": r.id,
        "robot": {"adapter": r.robot_adapter},
        "in_config": r.in_config,
        "active_version": active_version,
        "cameras": [
            {
                "id": c.camera_id,
                "serial": c.serial,
                "role": c.role,
                "parent": c.parent,
                "width": c.width,
                "height": c.height,
                "model": c.model,
                "in_config": c.in_config,
            }
            for c in r.cameras
        ],
    }


def metric_json(m: MetricRecord) -> dict[str, Any]:
    return {
        "camera_id": m.camera_id,
        "kind": m.kind,
        "value": m.value,
        "unit": m.unit,
        "threshold": m.threshold,
        "flagged": m.flagged,
        "n_samples": m.n_samples,
        "detail": m.detail,
    }


def episode_json(e: EpisodeRecord, metrics: list[MetricRecord]) -> dict[str, Any]:
    return {
        "episode_id": e.episode_id,
        "rig_id": e.rig_id,
        "status": e.status,
        "started_at": e.started_at,
        "ended_at": e.ended_at,
        "calibration_version": e.calibration_version,
        "flagged": e.flagged,
        "metrics": [metric_json(m) for m in metrics],
    }
