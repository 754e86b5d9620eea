"""Episodes: start (pins the active version), end, get, list, the pinned calibration."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response

from service.api import gate as recording_gate
from service.api.auth import role
from service.api.camera_files import camera_response, select, version_with
from service.api.context import Ctx, EpisodeIdPath, RigId
from service.api.lerobot import lerobot_columns
from service.api.render import episode_json, version_json
from service.api.schemas import EpisodeEndIn, EpisodeStartIn
from service.errors import NotFound, RecordingBlocked
from service.storage import UnitOfWork

router = APIRouter(prefix="/v1/rigs/{rig}/episodes", tags=["episodes"])


@router.post(
    "",
    status_code=201,
    **role("ingest"),
    responses={200: {"description": "the same start again: the same answer"}},
)
def start_episode(ctx: Ctx, rig: RigId, body: EpisodeStartIn) -> JSONResponse:
    """Start an episode: pins the version active now. Repeating it answers the same (200).

    ``gate`` says whether the rig may record (GET .../gate); with the rig's ``gate.enforce``
    a start the gate refuses is 409 ``recording_blocked`` and records nothing.
    """
    with ctx.db.write() as uow:
        g = recording_gate.check(uow, ctx.settings, rig)
        if g.enforce and not g.ok and not _started(uow, rig, body.episode_id):
            raise RecordingBlocked(
                f"rig {rig!r} may not record: " + "; ".join(r.message for r in g.reasons),
                details={"gate": g.to_json()},
            )
        started = uow.episodes.start(rig, body.episode_id, body.started_at, gate=g.to_json())
        ep = started.episode
        version = (
            uow.calibrations.get(rig, ep.calibration_version)
            if ep.calibration_version is not None
            else None
        )
    return JSONResponse(
        {
            "episode_id": ep.episode_id,
            "rig_id": ep.rig_id,
            "started_at": ep.started_at,
            "calibration_version": ep.calibration_version,
            "calibration": version_json(version) if version else None,
            "gate": ep.gate if ep.gate is not None else g.to_json(),
        },
        status_code=201 if started.created else 200,
    )


@router.post("/{episode}/end", status_code=202, **role("ingest"))
def end_episode(
    ctx: Ctx, rig: RigId, episode: EpisodeIdPath, body: EpisodeEndIn, request: Request
) -> dict[str, Any]:
    """End an episode; its analysis runs once its accepted frames are processed."""
    with ctx.db.write() as uow:
        ep = uow.episodes.end(rig, episode, body.ended_at)
        metrics = uow.episodes.metrics(ep.pk)
    ended = getattr(request.app.state, "on_episode_ended", None)
    if ended is not None:
        ended(ep.pk)  # the daemon's analyzer: runs it now if no frame of it is still queued
    return episode_json(ep, metrics)


@router.get("", **role("read"))
def list_episodes(
    ctx: Ctx,
    rig: RigId,
    flagged: bool | None = None,
    since: Annotated[
        float | None, Query(description="started_at >= since", allow_inf_nan=False)
    ] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> dict[str, Any]:
    """Episodes, newest first (by started_at)."""
    with ctx.db.read() as uow:
        eps = uow.episodes.recent(rig, flagged=flagged, since=since, limit=limit)
        out = [episode_json(e, uow.episodes.metrics(e.pk)) for e in eps]
    return {"episodes": out}


@router.get("/{episode}", **role("read"))
def get_episode(ctx: Ctx, rig: RigId, episode: EpisodeIdPath) -> dict[str, Any]:
    """One episode with its metrics."""
    with ctx.db.read() as uow:
        ep = uow.episodes.get(rig, episode)
        return episode_json(ep, uow.episodes.metrics(ep.pk))


@router.get(
    "/{episode}/calibration",
    **role("read"),
    responses={200: {"content": {"application/yaml": {}, "text/plain": {}}}},
)
def episode_calibration(
    ctx: Ctx,
    rig: RigId,
    episode: EpisodeIdPath,
    format: Literal["json", "ros", "opencv", "kalibr", "mrcal", "lerobot"] = "json",
    camera: Annotated[str | None, Query(max_length=64, description="one camera's id")] = None,
    width: Annotated[int | None, Query(gt=0, le=100_000)] = None,
    height: Annotated[int | None, Query(gt=0, le=100_000)] = None,
    crop: Annotated[
        str | None, Query(max_length=64, description="x,y,w,h: pixels of the full image")
    ] = None,
) -> Response:
    """The calibration version pinned when the episode started.

    ``format=lerobot``: flat keys for a LeRobot ``meta/episodes`` row (``calibration/version``,
    ``calibration/<camera>/K`` row-major 9, ``.../dist``, ``.../T_base_camera`` or
    ``.../T_ee_camera`` row-major 16, ``.../width``, ``.../height``, ``.../model``).
    ``ros``, ``opencv`` and ``mrcal`` hold one camera (``&camera=ID``); ``kalibr`` every camera
    (or ``&camera=ID``'s). ``&crop=x,y,w,h`` (pixels of the full image) then
    ``&width=&height=`` give the calibration of the cropped, resized image of one camera.
    """
    with ctx.db.read() as uow:
        ep = uow.episodes.get(rig, episode)
        if ep.calibration_version is None:
            raise NotFound(
                f"episode {episode!r} started while rig {rig!r} had no active calibration",
                details={"episode_id": episode},
            )
        v = uow.calibrations.get(rig, ep.calibration_version)
    plain = camera is None and width is None and height is None and crop is None
    if format == "json" and plain:
        return JSONResponse(version_json(v))
    if format == "lerobot" and plain:
        return JSONResponse(lerobot_columns(v))
    cams = select(v.cameras, camera=camera, width=width, height=height, crop=crop)
    if format == "json":
        return JSONResponse(version_with(v, cams))
    if format == "lerobot":
        return JSONResponse(lerobot_columns(dataclasses.replace(v, cameras=tuple(cams))))
    return camera_response(cams, format)


def _started(uow: UnitOfWork, rig: str, episode_id: str) -> bool:
    """Whether this episode was started before (a repeated start answers as the first did)."""
    try:
        uow.episodes.get(rig, episode_id)
    except NotFound:
        return False
    return True
