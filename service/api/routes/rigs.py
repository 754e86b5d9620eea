"""Rigs and the service status."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from service.api.auth import role
from service.api.context import Ctx, RigId
from service.api.render import rig_json

router = APIRouter(prefix="/v1", tags=["rigs"])


@router.get("/status", **role("read"))
def status(ctx: Ctx) -> dict[str, Any]:
    """Every rig with its active calibration version."""
    with ctx.db.read() as uow:
        rigs = uow.rigs.all()
        out = []
        for r in rigs:
            active = uow.calibrations.active(r.id)
            out.append(
                {
                    "rig_id": r.id,
                    "in_config": r.in_config,
                    "active_version": active.id if active else None,
                    "active_since": (
                        active.activated_at.isoformat().replace("+00:00", "Z")
                        if active and active.activated_at
                        else None
                    ),
                    "cameras": [
                        {
                            "camera_id": c.camera_id,
                            "role": c.role,
                            "calibrated": bool(active and active.camera(c.camera_id)),
                        }
                        for c in r.cameras
                        if c.in_config
                    ],
                }
            )
    return {"rigs": out}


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
