"""Calibration versions: history, active, active-at, one version, one camera; import, activate."""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, Path, Query, Request
from fastapi.responses import Response

from service.api.auth import role
from service.api.camera_files import (
    CameraFormat,
    ImportRoute,
    camera_response,
    deferred_file_error,
    pending_poses,
    select,
)
from service.api.context import Ctx, RigId
from service.api.render import version_json
from service.api.schemas import CalibrationImport, CameraCalibrationIn, TagReferenceIn
from service.calibration.model import (
    ID_PATTERN,
    PARENT_BASE,
    PARENT_EE,
    CameraCalibration,
    TagReference,
)
from service.calibration.resize import adjust
from service.errors import BadInput, NotFound
from service.storage import CameraRecord, RigRecord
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


_FILE_TYPES = {"schema": {"type": "string"}}


@router.get(
    "/{version_id}/cameras/{cam}",
    **role("read"),
    responses={
        200: {"content": {"application/yaml": {}, "text/plain": {}}},
    },
)
def get_camera(
    ctx: Ctx,
    rig: RigId,
    version_id: VersionId,
    cam: Annotated[str, Path(description="camera id")],
    format: CameraFormat = "json",
    width: Annotated[int | None, Query(gt=0, le=100_000)] = None,
    height: Annotated[int | None, Query(gt=0, le=100_000)] = None,
    crop: Annotated[
        str | None, Query(max_length=64, description="x,y,w,h: pixels of the full image")
    ] = None,
) -> Response:
    """One camera of a version, optionally cropped, then rescaled to another resolution.

    A crop ``x,y,w,h`` moves the principal point by (-x, -y); a rescale scales focal lengths and
    principal point per axis under the pixel-centre convention (cx' = (cx + 0.5) * w'/w - 0.5);
    distortion is unchanged. ``ros`` is camera_info YAML, ``opencv`` FileStorage YAML,
    ``kalibr`` a one-camera camchain, ``mrcal`` a ``.cameramodel``.
    """
    with ctx.db.read() as uow:
        v = uow.calibrations.get(rig, version_id)
    if v.camera(cam) is None:
        raise NotFound(
            f"version {version_id} has no camera {cam!r}; it has "
            f"{', '.join(x.camera_id for x in v.cameras)}",
            details={"version_id": version_id, "camera_id": cam},
        )
    cams = select(v.cameras, camera=cam, width=width, height=height, crop=crop)
    return camera_response(cams, format)


def import_version(
    ctx: Ctx,
    rig: RigId,
    body: CalibrationImport,
    request: Request,
    activate: bool = False,
    camera: Annotated[
        str | None,
        Query(
            pattern=ID_PATTERN.pattern,
            description="a file body's camera: names it (an mrcal file names none) or picks "
            "one camera of a camchain",
        ),
    ] = None,
) -> dict[str, Any]:
    """Import a version as a candidate (``?activate=true`` activates it in the same step).

    Each camera must be of its configured model and image size (422 naming the camera, the
    configured and the given value); a calibration of a smaller or larger image of the same
    aspect ratio is rescaled to the configured size (as ``GET ...?width=&height=`` rescales).
    A tag reference must name one of the rig's ``fixed_tags.ids``. The body is the import JSON, or whatever a GET returned for a version (the version object,
    one camera, the LeRobot columns, a camera file of any format: ROS, OpenCV YAML/XML, Kalibr
    camchain, mrcal, calwatch YAML). A camera whose file has no mounting keeps the one of the
    active version.
    """
    pending = set(pending_poses(request))
    rig_cfg = ctx.settings.rig(rig)
    fixed_ids = (
        None
        if rig_cfg is None  # a rig of another daemon's config: its tags are not known here
        else frozenset(rig_cfg.fixed_tags.ids if rig_cfg.fixed_tags else ())
    )
    with ctx.db.write() as uow:
        r = uow.rigs.require(rig)
        cams = _cameras(r, body.cameras)
        if pending:
            cams = _keep_mountings(cams, pending, uow.calibrations.active(rig), rig)
        refs = _references(cams, body.tag_references, r, fixed_ids)
        v = uow.calibrations.create(
            rig, cameras=cams, tag_references=refs, source="import", note=body.note
        )
        if activate:
            v = uow.calibrations.activate(rig, v.id)
    return version_json(v)


_import_role = role("admin")
router.add_api_route(
    "",
    import_version,
    methods=["POST"],
    status_code=201,
    dependencies=[*_import_role["dependencies"], Depends(deferred_file_error)],
    openapi_extra={
        **_import_role["openapi_extra"],
        "requestBody": {
            "content": {
                "application/yaml": _FILE_TYPES,
                "application/xml": _FILE_TYPES,
                "text/plain": _FILE_TYPES,
            }
        },
    },
    route_class_override=ImportRoute,
)


def _keep_mountings(
    cams: list[CameraCalibration], pending: set[str], active: Any, rig: str
) -> list[CameraCalibration]:
    """Cameras whose file gave no mounting take it from the active version."""
    out = []
    for c in cams:
        if c.camera_id in pending:
            prev = active.camera(c.camera_id) if active is not None else None
            if prev is None:
                raise BadInput(
                    f"camera {c.camera_id}: the file gives no mounting (parent, T_parent_camera) "
                    f"and rig {rig!r} has no active calibration of it to keep one from; import a "
                    "file with the pose (calwatch, or opencv/kalibr/mrcal written by calwatch)",
                    details={"camera_id": c.camera_id},
                )
            c = dataclasses.replace(c, parent=prev.parent, T_parent_camera=prev.T_parent_camera)
        out.append(c)
    return out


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
        out[-1] = _as_configured(out[-1], known, rig.id, where)
    return out


def _as_configured(
    cal: CameraCalibration, known: CameraRecord, rig_id: str, where: str
) -> CameraCalibration:
    """``cal`` at its configured size; 422 when its model or aspect ratio contradicts the
    config (what the rig sends frames of is what the calibration must describe)."""
    m = cal.intrinsics
    cam = cal.camera_id
    if m.model != known.model:
        raise BadInput(
            f"{where}.model: camera {cam!r} of rig {rig_id!r} is configured as a "
            f"{known.model} camera but the import gives a {m.model} model; send that camera's "
            f"{known.model} calibration, or change its model in the rig config (and restart)",
            details={
                "key": f"{where}.model",
                "camera_id": cam,
                "configured": known.model,
                "given": m.model,
            },
        )
    size, want = (m.width, m.height), (known.width, known.height)
    if size == want:
        return cal
    if m.width * known.height != m.height * known.width:
        raise BadInput(
            f"{where}: camera {cam!r} of rig {rig_id!r} is configured at "
            f"{known.width}x{known.height} px but the import is for {m.width}x{m.height} px "
            "(another aspect ratio: another stream mode or a crop); send the calibration of "
            f"the {known.width}x{known.height} stream, or change width and height in the rig "
            "config (and restart)",
            details={
                "key": f"{where}.width",
                "camera_id": cam,
                "configured": f"{known.width}x{known.height}",
                "given": f"{m.width}x{m.height}",
            },
        )
    # the same image at another resolution: focal lengths and principal point scale
    return adjust(cal, size=want)


def _references(
    cams: list[CameraCalibration],
    given: list[TagReferenceIn],
    rig: RigRecord,
    fixed_ids: frozenset[int] | None,
) -> list[TagReference]:
    """The tag references; each names a camera of this version (or none) and, when the rig's
    config is known here (``fixed_ids``), one of its ``fixed_tags.ids``."""
    ids = {c.camera_id for c in cams}
    out = []
    for i, t in enumerate(given):
        if fixed_ids is not None and t.tag_id not in fixed_ids:
            listed = ", ".join(str(x) for x in sorted(fixed_ids)) or "none"
            raise BadInput(
                f"tag_references[{i}].tag_id: tag {t.tag_id} is not one of rig {rig.id!r}'s "
                f"fixed_tags.ids ({listed}); drop that reference, or add the tag to "
                "fixed_tags.ids in the rig config (and restart)",
                details={
                    "key": f"tag_references[{i}].tag_id",
                    "value": t.tag_id,
                    "fixed_tags": sorted(fixed_ids),
                },
            )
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
