"""Offline jobs (intrinsics): their state, and the candidate version a finished one made."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path

from service.api.auth import role
from service.api.context import Ctx, RigId
from service.api.render import iso
from service.storage.repos.jobs import JobRecord

router = APIRouter(prefix="/v1", tags=["jobs"])

JobId = Annotated[int, Path(ge=1, le=2**31 - 1, description="job id")]


def job_json(j: JobRecord) -> dict[str, Any]:
    """A job: ``state`` queued|running|succeeded|failed, ``result_version``, ``report``, ``error``."""
    links = {"job": f"/v1/jobs/{j.id}"}
    if j.result_version is not None:
        base = f"/v1/rigs/{j.rig_id}/calibrations/{j.result_version}"
        links |= {"version": base, "report": f"{base}/report"}
    return {
        "job_id": j.id,
        "rig_id": j.rig_id,
        "camera_id": j.camera_id,
        "kind": j.kind,
        "state": j.state,
        "created_at": iso(j.created_at),
        "started_at": iso(j.started_at),
        "finished_at": iso(j.finished_at),
        "result_version": j.result_version,
        "report": j.report,
        "error": j.error,
        "links": links,
    }


@router.get("/jobs/{job_id}", **role("read"))
def get_job(ctx: Ctx, job_id: JobId) -> dict[str, Any]:
    """One offline job."""
    with ctx.db.read() as uow:
        return job_json(uow.jobs.get(job_id))


@router.get("/rigs/{rig}/jobs/{job_id}", **role("read"))
def get_rig_job(ctx: Ctx, rig: RigId, job_id: JobId) -> dict[str, Any]:
    """One offline job of this rig."""
    with ctx.db.read() as uow:
        return job_json(uow.jobs.get(job_id, rig_id=rig))
