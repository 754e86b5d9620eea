"""Metric time series: ``GET /v1/rigs/{rig}/drift``."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from service.api.auth import role
from service.api.context import Ctx, RigId
from service.calibration.model import ID_PATTERN
from service.errors import BadInput
from service.monitoring import UNITS

router = APIRouter(prefix="/v1/rigs/{rig}", tags=["monitoring"])


@router.get("/drift", **role("read"))
def drift(
    ctx: Ctx,
    rig: RigId,
    camera: Annotated[
        str | None, Query(max_length=64, pattern=ID_PATTERN.pattern, description="a camera id")
    ] = None,
    kind: Annotated[str | None, Query(max_length=48, description="a metric kind")] = None,
    since: Annotated[
        float | None,
        Query(description="episodes ended at or after this robot time", allow_inf_nan=False),
    ] = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> dict[str, Any]:
    """The newest ``limit`` metric values (oldest first), one per episode, camera and kind.

    ``kind`` is one of API.md's metric kinds; another is a 422 that lists them.
    """
    if kind is not None and kind not in UNITS:
        raise BadInput(
            f"kind: {kind!r} is not a metric kind; the kinds are {', '.join(sorted(UNITS))}",
            details={"kind": kind, "kinds": sorted(UNITS)},
        )
    with ctx.db.read() as uow:
        uow.rigs.require(rig)
        points = uow.metrics.series(rig, camera_id=camera, kind=kind, since=since, limit=limit)
    return {
        "rig_id": rig,
        "points": [
            {
                "camera_id": p.camera_id or None,
                "kind": p.kind,
                "episode_id": p.episode_id,
                "timestamp": p.timestamp,
                "value": p.value,
                "unit": p.unit,
                "threshold": p.threshold,
                "flagged": p.flagged,
                "n_samples": p.n_samples,
                "calibration_version": p.calibration_version,
                "detail": p.detail,
            }
            for p in points
        ],
    }
