"""A version's calibration report: JSON, or the HTML page with its plots."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response

from service.api.auth import role
from service.api.context import Ctx, RigId
from service.api.reports import version_report_html, version_report_json
from service.storage import VersionRecord

router = APIRouter(prefix="/v1/rigs/{rig}/calibrations", tags=["calibrations"])

VersionId = Annotated[int, Path(ge=1, le=2**31 - 1, description="calibration version id")]


@router.get(
    "/{version_id}/report",
    **role("read"),
    responses={200: {"content": {"application/json": {}, "text/html": {}}}},
)
async def get_report(ctx: Ctx, rig: RigId, version_id: VersionId, request: Request) -> Response:
    """The version's report (rms, per-view errors, coverage, rejected frames, validation).

    ``Accept: text/html`` gives the page with its plots: per-view errors, residual scatter,
    corner coverage map, parameter uncertainty.
    """

    def load() -> VersionRecord:
        with ctx.db.read() as uow:
            return uow.calibrations.get(rig, version_id)

    v = await run_in_threadpool(load)
    if "text/html" in request.headers.get("accept", ""):
        return HTMLResponse(await run_in_threadpool(version_report_html, v))
    return JSONResponse(version_report_json(v))
