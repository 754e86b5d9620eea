"""Alerts: the list (role read) and the acknowledgement (role admin).

An alert reads like the ``data`` of its webhook event (times in Unix seconds), plus its
``state``, ``clean_episodes`` and who acknowledged it when. An ack is a note for operators: it
changes no state and sends nothing.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Path, Query

from service.alerts.events import Links
from service.alerts.rules import AlertState
from service.api.auth import Principal, Requires, role
from service.api.context import Ctx, check_rig_id
from service.storage.repos.alerts import AlertRecord

router = APIRouter(prefix="/v1/alerts", tags=["alerts"])

AlertId = Annotated[int, Path(ge=1, le=2**31 - 1, description="alert id")]


def alert_json(r: AlertRecord, *, base_url: str) -> dict[str, Any]:
    a = r.alert
    links = Links(base_url=base_url)
    return {
        "id": a.id,
        "rig_id": a.rig_id,
        "camera_id": a.camera_id,
        "kind": a.kind.value,
        "severity": a.severity.value,
        "state": a.state.value,
        "summary": a.summary,
        "value": a.value,
        "threshold": a.threshold,
        "unit": a.unit,
        "episode_id": a.episode_id,
        "started_at": a.started_at,
        "resolved_at": a.resolved_at,
        "clean_episodes": a.clean_episodes,
        "acked_at": None if r.acked_at is None else r.acked_at.timestamp(),
        "acked_by": r.acked_by,
        "links": {"status": links.status(), "episode": links.episode(a)},
    }


@router.get("", **role("read"))
def list_alerts(
    ctx: Ctx,
    state: Annotated[Literal["firing", "resolved"] | None, Query()] = None,
    rig: Annotated[str | None, Query(description="rig id")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> dict[str, Any]:
    """Alerts newest first, optionally only ``firing`` or ``resolved`` ones of one rig."""
    with ctx.db.read() as uow:
        if rig is not None:
            uow.rigs.require(check_rig_id(rig))
        records = uow.alerts.list_by(
            state=None if state is None else AlertState(state),
            rig_id=rig,
            limit=limit,
            offset=offset,
        )
    base = ctx.settings.public_url
    return {"alerts": [alert_json(r, base_url=base) for r in records]}


@router.post(
    "/{alert_id}/ack",
    openapi_extra={"x-required-role": "admin"},
    responses={404: {"description": "no such alert"}},
)
def ack_alert(
    ctx: Ctx,
    alert_id: AlertId,
    who: Annotated[Principal, Depends(Requires("admin"))],
) -> dict[str, Any]:
    """Acknowledge an alert (a second ack keeps the first one's time and name)."""
    with ctx.db.write() as uow:
        record = uow.alerts.ack(alert_id, by=who.name, now=uow.now())
    return alert_json(record, base_url=ctx.settings.public_url)
