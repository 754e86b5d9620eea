"""Alert sinks: their state (role read) and re-enabling one a 410 disabled (role admin).

A sink is listed as configured (``alerts:`` of the config: name and kind, never its URL,
which for Slack is a credential) with what the outbox knows of it: ``enabled`` or
``disabled`` (a 410 Gone disables it until an operator re-enables it, across restarts),
how many events it holds (undelivered, still to be sent), its last failed attempt and its
last delivery. Re-enabling makes the held events due at once; the sink's worker delivers
them in their (rig, camera, kind) order.
"""

from __future__ import annotations

import logging
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path

from service.api.auth import Principal, Requires, role
from service.api.context import Ctx
from service.errors import NotFound
from service.storage.outbox import SinkState

router = APIRouter(prefix="/v1/alerts/sinks", tags=["alerts"])
log = logging.getLogger("calwatch.alerts")

SinkName = Annotated[str, Path(min_length=1, max_length=64, description="sink name")]


def _t(t: datetime | None) -> float | None:
    return None if t is None else t.timestamp()


def sink_json(kind: str, s: SinkState) -> dict[str, Any]:
    """One sink as the API shows it (times in Unix seconds)."""
    return {
        "name": s.name,
        "kind": kind,
        "state": "enabled" if s.enabled else "disabled",
        "held_events": s.held,
        "disabled_at": _t(s.disabled_at),
        "disabled_reason": s.disabled_reason,
        "last_error": None
        if s.last_error is None
        else {"message": s.last_error, "status": s.last_status, "at": _t(s.last_error_at)},
        "last_delivered_at": _t(s.last_delivered_at),
    }


def _configured(ctx: Ctx) -> dict[str, str]:
    return {s.sink_name: s.kind for s in ctx.settings.alerts}


@router.get("", **role("read"))
def list_sinks(ctx: Ctx) -> dict[str, Any]:
    """Every configured alert sink: enabled or disabled, held events, last error."""
    kinds = _configured(ctx)
    with ctx.db.read() as uow:
        states = uow.outbox.sink_states(list(kinds))
    return {"sinks": [sink_json(kinds[s.name], s) for s in states]}


@router.post(
    "/{name}/enable",
    openapi_extra={"x-required-role": "admin"},
    responses={404: {"description": "no sink of that name is configured"}},
)
def enable_sink(
    ctx: Ctx,
    name: SinkName,
    who: Annotated[Principal, Depends(Requires("admin"))],
) -> dict[str, Any]:
    """Re-enable a sink (a 410 disabled it): its held events go out at once, in order.

    An enabled sink is left as it is (its retries keep their schedule).
    """
    kinds = _configured(ctx)
    if name not in kinds:
        raise NotFound(
            f"no alert sink {name!r} is configured; GET /v1/alerts/sinks lists them",
            details={"sink": name, "configured": sorted(kinds)},
        )
    with ctx.db.write() as uow:
        was = uow.outbox.sink_states([name])[0]
        held = uow.outbox.enable_sink(name, now=uow.now().timestamp())
        (state,) = uow.outbox.sink_states([name])
    if not was.enabled:
        log.warning(
            "alert sink %s re-enabled by %s; %d held events to deliver", name, who.name, held
        )
    return {**sink_json(kinds[name], state), "was_disabled": not was.enabled}
