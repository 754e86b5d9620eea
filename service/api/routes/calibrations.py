"""Calibration versions: history, active, active-at, one version, one camera; import, activate."""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Path, Query
from fastapi.responses import JSONResponse, Response

from service.api.auth import role
from service.api.context import Ctx, RigId
from service.api.render import camera_json, version_json
from service.api.schemas import CalibrationImport, CameraCalibrationIn, TagReferenceIn
from service.calibration.formats import to_opencv_yaml, to_ros_yaml
from service.calibration.model import PARENT_BASE, PARENT_EE, CameraCalibration, TagReference
from service.errors import BadInput, NotFound
from service.storage import RigRecord
from service.vision.camera import CameraModel

router = APIRouter(prefix="/v1/rigs/{rig}/calibrations", tags=["calibrations"])

VersionId = Annotated[int, Path(ge=1, le=2**31 - 1, description="calibration version id")]


@router.get("", **role("read"))
def history(
    ctx: Ctx,
    rig: RigId,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> dict[str, Any]:
    """Every version of the rig, newest first."""
    with ctx.db.read() as uow:
        versions = uow.calibrations.history(rig, limit=limit, offset=offset)
    return {"calibrations": [version_json(v) for v in versions]}


@router.get("/active", **role("read"))
def active(ctx: Ctx, rig: RigId) -> dict[str, Any]:
    """The version active now."""
    with ctx.db.read() as uow:
        v = uow.calibrations.active(rig)
    if v is None:
        raise NotFound(
            f"rig {rig!r} has no active calibration; import one with "
            f"POST /v1/rigs/{rig}/calibrations?activate=true",
            details={"rig_id": rig},
        )
    return version_json(v)


@router.get("/active-at", **role("read"))
def active_at(
    ctx: Ctx,
    rig: RigId,
    t: Annotated[float, Query(description="robot time (Unix seconds)", allow_inf_nan=False)],
) -> dict[str, Any]:
    """The version that was active at robot time ``t``."""
    with ctx.db.read() as uow:
        v = uow.calibrations.active_at(rig, t)
    if v is None:
        raise NotFound(
            f"rig {rig!r} had no active calibration at t={t}", details={"rig_id": rig, "t": t}
        )
    return version_json(v)


@router.get("/{version_id}", **role("read"))
def get_version(ctx: Ctx, rig: RigId, version_id: VersionId) -> dict[str, Any]:
    """One version."""
    with ctx.db.read() as uow:
        return version_json(uow.calibrations.get(rig, version_id))


@router.get(
    "/{version_id}/cameras/{cam}",
    **role("read"),
    responses={200: {"content": {"application/yaml": {}}}},
)
def get_camera(
    ctx: Ctx,
    rig: RigId,
    version_id: VersionId,
    cam: Annotated[str, Path(description="camera id")],
    format: Literal["json", "ros", "opencv"] = "json",
    width: Annotated[int | None, Query(gt=0, le=100_000)] = None,
    height: Annotated[int | None, Query(gt=0, le=100_000)] = None,
) -> Response:
    """One camera of a version, optionally rescaled to another resolution.

    Focal lengths and principal point scale per axis under the pixel-centre convention
    (cx' = (cx + 0.5) * w'/w - 0.5); distortion is unchanged. ``ros`` is camera_info YAML,
    ``opencv`` FileStorage YAML.
    """
    with ctx.db.read() as uow:
        v = uow.calibrations.get(rig, version_id)
    c = v.camera(cam)
    if c is None:
        raise NotFound(
            f"version {version_id} has no camera {cam!r}; it has "
            f"{', '.join(x.camera_id for x in v.cameras)}",
            details={"version_id": version_id, "camera_id": cam},
        )
    if (width is None) != (height is None):
        raise BadInput("give both width and height to rescale, or neither")
    if width is not None and height is not None:
        c = dataclasses.replace(c, intrinsics=c.intrinsics.scaled(width, height))
    if format == "ros":
        return Response(to_ros_yaml(c), media_type="application/yaml")
    if format == "opencv":
        return Response(to_opencv_yaml(c), media_type="application/yaml")
    return JSONResponse(camera_json(c))


@router.post("", status_code=201, **role("admin"))
def import_version(
    ctx: Ctx,
    rig: RigId,
    body: CalibrationImport,
    activate: bool = False,
) -> dict[str, Any]:
    """Import a version as a candidate (``?activate=true`` activates it in the same step)."""
    with ctx.db.write() as uow:
        r = uow.rigs.require(rig)
        cams = _cameras(r, body.cameras)
        refs = _references(cams, body.tag_references)
        v = uow.calibrations.create(
            rig, cameras=cams, tag_references=refs, source="import", note=body.note
        )
        if activate:
            v = uow.calibrations.activate(rig, v.id)
    return version_json(v)


@router.post("/{version_id}/activate", **role("admin"))
def activate_version(ctx: Ctx, rig: RigId, version_id: VersionId) -> dict[str, Any]:
    """Make this version the active one (also how a rollback is done)."""
    with ctx.db.write() as uow:
        v = uow.calibrations.activate(rig, version_id)
    return version_json(v)


def _cameras(rig: RigRecord, given: list[CameraCalibrationIn]) -> list[CameraCalibration]:
    ids = [c.camera_id for c in given]
    parents_ok = {PARENT_BASE, PARENT_EE} | {c.parent for c in rig.cameras} | set(ids)
    out = []
    for i, c in enumerate(given):
        where = f"cameras[{i}]"
        known = rig.camera(c.camera_id)
        if known is None:
            raise BadInput(
                f"{where}.camera_id: rig {rig.id!r} has no camera {c.camera_id!r}; "
                f"its cameras are {', '.join(x.camera_id for x in rig.cameras)}",
                details={"key": f"{where}.camera_id", "value": c.camera_id},
            )
        parent = c.parent or known.parent
        if parent not in parents_ok or parent == c.camera_id:
            raise BadInput(
                f"{where}.parent: {parent!r} is not base, ee, a link of the rig or another "
                "camera of this version",
                details={"key": f"{where}.parent", "value": parent},
            )
        try:
            model = CameraModel(
                model=c.model,
                width=c.width,
                height=c.height,
                K=np.asarray(c.K, dtype=np.float64),
                dist=np.asarray(c.dist, dtype=np.float64),
            )
            out.append(
                CameraCalibration(
                    camera_id=c.camera_id,
                    serial=c.serial or known.serial,
                    intrinsics=model,
                    parent=parent,
                    T_parent_camera=c.T_parent_camera.T(),
                    rms_px=c.rms_px,
                    time_offset_s=c.time_offset_s,
                )
            )
        except ValueError as e:
            raise BadInput(f"{where}: {e}", details={"key": where}) from None
        if not all(math.isfinite(x) for x in model.K.ravel()):
            raise BadInput(f"{where}.K must be finite", details={"key": f"{where}.K"})
    return out


def _references(cams: list[CameraCalibration], given: list[TagReferenceIn]) -> list[TagReference]:
    ids = {c.camera_id for c in cams}
    out = []
    for i, t in enumerate(given):
        if t.camera_id is not None and t.camera_id not in ids:
            raise BadInput(
                f"tag_references[{i}].camera_id: {t.camera_id!r} is not a camera of this version "
                "(use null for a rig-wide reference)",
                details={"key": f"tag_references[{i}].camera_id", "value": t.camera_id},
            )
        out.append(
            TagReference(
                tag_id=t.tag_id,
                camera_id=t.camera_id,
                T_base_tag=t.T_base_tag.T(),
                n_frames=t.n_frames,
            )
        )
    keys = [(t.tag_id, t.camera_id) for t in out]
    if len(set(keys)) != len(keys):
        raise BadInput("tag_references lists one (tag_id, camera_id) pair at most once")
    return out
