"""Recalibration and validation runs: start one (admin), follow them (read).

A run starts at once in the background and answers 202 with its ``run_id``; while the rig has
an unfinished run (recalibration or validation: both drive the robot) a new one is 409
``recalibration_running``. Runs are API.md's recalibration run object; a validation run also
lists the report it stored on the version it validated.

Arming (API.md "Runs and sinks"): with ``recalibration.require_armed`` an automatic run waits as
``waiting_for_arm`` until an admin arms the rig (``POST .../recalibrations/arm`` ``{"for_s"}``,
0 disarms, as does ``DELETE``) and no episode records; ``GET .../recalibrations/arm`` tells the
arm, until when, and why a run would wait.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Request
from fastapi.responses import JSONResponse
from pydantic import Field

from service.api.auth import role
from service.api.context import Ctx, RigId
from service.api.schemas import _In
from service.errors import NotFound, Unavailable
from service.recalibration.manager import Recalibrations
from service.storage.repos.recalibrations import RunKind, RunRecord

router = APIRouter(prefix="/v1/rigs/{rig}", tags=["recalibrations"])

RunId = Annotated[int, Path(ge=1, le=2**31 - 1, description="run id")]
_TEXT = r"^[^\x00-\x1f\x7f]*$"


class RunStart(_In):
    reason: Annotated[str, Field(max_length=500, pattern=_TEXT)] = ""


#: The longest arm one request gives (s): a week; an operator re-arms beyond it.
MAX_ARM_S = 7 * 24 * 3600.0


class ArmBody(_In):
    for_s: Annotated[float, Field(ge=0.0, le=MAX_ARM_S)]


def _iso(dt: Any) -> str | None:
    return None if dt is None else dt.isoformat().replace("+00:00", "Z")


def run_json(run: RunRecord) -> dict[str, Any]:
    """API.md's recalibration run object (plus ``kind`` and the run's figures)."""
    total = run.poses_total
    eta = run.detail.get("eta_s")
    return {
        "run_id": run.id,
        "rig_id": run.rig_id,
        "kind": run.kind,
        "reason": run.reason,
        "trigger": run.trigger,
        "state": run.state,
        "progress": {
            "poses_done": run.poses_done,
            "poses_total": total,
            "fraction": 1.0
            if run.state == "succeeded"
            else (run.poses_done / total if total else 0.0),
            "eta_s": 0.0 if run.finished else eta,
        },
        "created_at": _iso(run.created_at),
        "started_at": _iso(run.started_at),
        "finished_at": _iso(run.finished_at),
        "result_version": run.result_version_id,
        "alert_id": run.alert_id,
        "validation": run.validation,
        "error": run.error,
        "figures": {
            k: run.detail[k] for k in ("compute_s", "robot_time_s", "elapsed_s") if k in run.detail
        },
    }


def _manager(request: Request) -> Recalibrations:
    mgr: Recalibrations | None = getattr(request.app.state, "recalibrations", None)
    if mgr is None:
        raise Unavailable("this service runs no recalibrations (no robot adapters were built)")
    return mgr


def _start(request: Request, rig: str, body: RunStart, kind: RunKind) -> JSONResponse:
    run = _manager(request).start(rig, reason=body.reason, trigger="manual", kind=kind)
    out = run_json(run)
    return JSONResponse(out, status_code=202, headers={"Location": _location(rig, run)})


def _location(rig: str, run: RunRecord) -> str:
    what = "validations" if run.kind == "validation" else "recalibrations"
    return f"/v1/rigs/{rig}/{what}/{run.id}"


def _get(ctx: Ctx, rig: str, run_id: int, kind: RunKind) -> dict[str, Any]:
    with ctx.db.read() as uow:
        run = uow.recalibrations.get(rig, run_id)
        reports = uow.recalibrations.reports(rig) if kind == "validation" else []
    if run.kind != kind:
        raise NotFound(
            f"run {run_id} of rig {rig!r} is a {run.kind} run; see {_location(rig, run)}",
            details={"rig_id": rig, "run_id": run_id},
        )
    out = run_json(run)
    if kind == "validation":
        mine = [r for r in reports if r.run_id == run.id]
        out["report"] = mine[0].report if mine else None
        out["validated_version"] = mine[0].version_id if mine else run.result_version_id
    return out


def _list(ctx: Ctx, rig: str, kind: RunKind, limit: int, offset: int) -> list[dict[str, Any]]:
    with ctx.db.read() as uow:
        runs = uow.recalibrations.list(rig, kind=kind, limit=limit, offset=offset)
    return [run_json(r) for r in runs]


Limit = Annotated[int, Query(ge=1, le=1000)]
Offset = Annotated[int, Query(ge=0, le=1_000_000)]


@router.post("/recalibrations", status_code=202, **role("admin"))
def start_recalibration(request: Request, rig: RigId, body: RunStart) -> JSONResponse:
    """Start an automated recalibration run (202 with its ``run_id``; 409 while one runs)."""
    return _start(request, rig, body, "recalibration")


@router.get("/recalibrations", **role("read"))
def list_recalibrations(
    ctx: Ctx, rig: RigId, limit: Limit = 100, offset: Offset = 0
) -> dict[str, Any]:
    """The rig's recalibration runs, newest first."""
    return {"recalibrations": _list(ctx, rig, "recalibration", limit, offset)}


@router.get("/recalibrations/arm", **role("read"))
def get_arm(request: Request, rig: RigId) -> dict[str, Any]:
    """Whether automatic runs need an arm, the arm and until when, what holds a run back."""
    return _manager(request).arm_status(rig)


@router.post("/recalibrations/arm", **role("admin"))
def arm(request: Request, rig: RigId, body: ArmBody) -> dict[str, Any]:
    """Arm the rig for automatic runs for ``for_s`` seconds from now (0 disarms); a run that
    waits starts at once if no episode records."""
    mgr = _manager(request)
    mgr.arm(rig, body.for_s)
    return mgr.arm_status(rig)


@router.delete("/recalibrations/arm", **role("admin"))
def disarm(request: Request, rig: RigId) -> dict[str, Any]:
    """Disarm the rig: automatic runs wait again (a run already executing is not stopped)."""
    mgr = _manager(request)
    mgr.arm(rig, 0.0)
    return mgr.arm_status(rig)


@router.get("/recalibrations/{run}", **role("read"))
def get_recalibration(ctx: Ctx, rig: RigId, run: RunId) -> dict[str, Any]:
    """One recalibration run: state, progress, result version, validation, error."""
    return _get(ctx, rig, run, "recalibration")


@router.post("/validations", status_code=202, **role("admin"))
def start_validation(request: Request, rig: RigId, body: RunStart) -> JSONResponse:
    """Validate the active calibration on the live rig (cross-camera consistency, robot
    projection over 20 positions, temporal alignment of a fast motion); 202 with its ``run_id``."""
    return _start(request, rig, body, "validation")


@router.get("/validations", **role("read"))
def list_validations(
    ctx: Ctx, rig: RigId, limit: Limit = 100, offset: Offset = 0
) -> dict[str, Any]:
    """The rig's validation runs, newest first."""
    return {"validations": _list(ctx, rig, "validation", limit, offset)}


@router.get("/validations/{run}", **role("read"))
def get_validation(ctx: Ctx, rig: RigId, run: RunId) -> dict[str, Any]:
    """One validation run and the report it stored on the version it validated."""
    return _get(ctx, rig, run, "validation")
