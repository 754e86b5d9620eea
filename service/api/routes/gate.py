"""The recording gate: may this rig record now (the question a start answers too)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from service.api import gate
from service.api.auth import role
from service.api.context import Ctx, RigId

router = APIRouter(prefix="/v1/rigs/{rig}", tags=["gate"])


@router.get("/gate", **role("read"))
def get_gate(ctx: Ctx, rig: RigId) -> dict[str, Any]:
    """Whether the rig may record now, and every reason it may not.

    ``reasons[].code``: ``drift_alert``, ``no_active_calibration``, ``camera_uncalibrated``,
    ``calibration_too_old``. With ``enforce`` true, an episode start while ``ok`` is false is
    answered 409 ``recording_blocked``.
    """
    with ctx.db.read() as uow:
        return gate.check(uow, ctx.settings, rig).detail_json()
