"""Rigs and the service status."""

from __future__ import annotations

from collections.abc import Iterable
from datetime import UTC, datetime
from typing import Any

from fastapi import APIRouter

from service.api.auth import role
from service.api.context import Ctx, RigId
from service.api.render import iso, metric_json, rig_json
from service.storage import MetricRecord

router = APIRouter(prefix="/v1", tags=["rigs"])


@router.get("/status", **role("read"))
def status(ctx: Ctx) -> dict[str, Any]:
    """Every rig: health (its worst camera's), active version, cameras, alerts, recalibration.

    A camera is ``stale`` when an episode records and it sent no frame for the rig's
    ``monitoring.stale_after_s``; ``error`` when an alert fires for it or its latest metric is
    flagged; ``warn`` when it has no calibration in the active version, its latest metrics
    could not be measured, or one is past 75 % of its threshold; else ``ok``. The rig's health
    is the worst of its cameras' (ok < warn < error < stale, as ROS's diagnostic aggregator).
    """
    now = datetime.fromtimestamp(ctx.db.clock(), UTC)
    with ctx.db.read() as uow:
        rigs = uow.rigs.all()
        out = []
        for r in rigs:
            cfg = ctx.settings.rig(r.id)
            stale_after_s = cfg.monitoring.stale_after_s if cfg else None
            active = uow.calibrations.active(r.id)
            latest = uow.metrics.latest(r.id)
            last = uow.frames.last_frames(r.id)
            recording = uow.frames.recording(r.id)
            firing = uow.alerts.firing(r.id)
            run = uow.status.running_recalibration(r.id)
            cams = []
            for c in r.cameras:
                if not c.in_config:
                    continue
                seen = last.get(c.camera_id)
                mine = [a for a in firing if a.camera_id == c.camera_id]
                health, reasons = camera_health(
                    calibrated=bool(active and active.camera(c.camera_id)),
                    latest=latest.get(c.camera_id, []),
                    alerts=[str(a.kind) for a in mine],
                    last_received=seen[1] if seen else None,
                    recording_since=min((e.created_at for e in recording), default=None),
                    now=now,
                    stale_after_s=stale_after_s,
                )
                cams.append(
                    {
                        "camera_id": c.camera_id,
                        "role": c.role,
                        "calibrated": bool(active and active.camera(c.camera_id)),
                        "health": health,
                        "reasons": reasons,
                        "last_frame_at": seen[0] if seen else None,
                        "last_frame_received_at": iso(seen[1]) if seen else None,
                        "metrics": [metric_json(m) for m in latest.get(c.camera_id, [])],
                    }
                )
            out.append(
                {
                    "rig_id": r.id,
                    "in_config": r.in_config,
                    "health": worst(str(c["health"]) for c in cams),
                    "active_version": active.id if active else None,
                    "active_since": iso(active.activated_at) if active else None,
                    "recording": [e.episode_id for e in recording],
                    "cameras": cams,
                    "alerts": [_alert_json(a) for a in firing],
                    "recalibration": run,
                }
            )
    return {"rigs": out}


#: ROS diagnostic levels: OK < WARN < ERROR < STALE.
HEALTH_LEVELS = ("ok", "warn", "error", "stale")
_NEAR_THRESHOLD = 0.75


def worst(healths: Iterable[str]) -> str:
    """The worst of some healths (``ok`` for none)."""
    return max(healths, key=HEALTH_LEVELS.index, default="ok")


def camera_health(
    *,
    calibrated: bool,
    latest: list[MetricRecord],
    alerts: list[str],
    last_received: datetime | None,
    recording_since: datetime | None,
    now: datetime,
    stale_after_s: float | None,
) -> tuple[str, list[str]]:
    """One camera's health and why (see :func:`status`)."""
    if recording_since is not None and stale_after_s is not None:
        since = max(last_received, recording_since) if last_received else recording_since
        silent_s = (now - since).total_seconds()
        if silent_s > stale_after_s:
            return "stale", [f"no frame for {silent_s:.0f} s while an episode records"]
    errors = [f"alert firing: {k}" for k in alerts]
    errors += [f"{m.kind} flagged" for m in latest if m.flagged]
    if errors:
        return "error", errors
    warns = [] if calibrated else ["no calibration in the active version"]
    warns += [
        f"{m.kind} not measured ({m.detail.get('reason', 'no data')})"
        for m in latest
        if m.value is None
    ]
    warns += [
        f"{m.kind} near its threshold"
        for m in latest
        if m.value is not None
        and m.threshold is not None
        and abs(m.value) > _NEAR_THRESHOLD * m.threshold
    ]
    return ("warn", warns) if warns else ("ok", [])


def _alert_json(a: Any) -> dict[str, Any]:
    return {
        "id": a.id,
        "camera_id": a.camera_id,
        "kind": str(a.kind),
        "severity": str(a.severity),
        "summary": a.summary,
        "value": a.value,
        "threshold": a.threshold,
        "unit": a.unit,
        "episode_id": a.episode_id,
        "started_at": iso(datetime.fromtimestamp(a.started_at, UTC)),
    }


@router.get("/rigs", **role("read"))
def list_rigs(ctx: Ctx) -> dict[str, Any]:
    """The rigs this service knows, with their cameras."""
    with ctx.db.read() as uow:
        rigs = uow.rigs.all()
        actives = {r.id: uow.calibrations.active(r.id) for r in rigs}
    return {"rigs": [rig_json(r, a.id if (a := actives[r.id]) else None) for r in rigs]}


@router.get("/rigs/{rig}", **role("read"))
def get_rig(ctx: Ctx, rig: RigId) -> dict[str, Any]:
    """One rig and its cameras."""
    with ctx.db.read() as uow:
        r = uow.rigs.require(rig)
        active = uow.calibrations.active(rig)
    return rig_json(r, active.id if active else None)
