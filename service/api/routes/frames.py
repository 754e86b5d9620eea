"""Frame ingest: ``POST /v1/rigs/{rig}/frames`` (multipart ``meta`` JSON + ``image``).

The body is read as it streams in and refused (413) as soon as it passes
``ingest.max_body_bytes`` (or at once when its Content-Length says so), so a 60 MB upload is
never held. The frame's bytes then go to the ingest pipeline in a worker thread (the spool's
fsync must not block the event loop); its errors are the API's (404, 413, 415, 422, 429, 507).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import AsyncGenerator
from typing import Any, Protocol

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.concurrency import run_in_threadpool

from service.api.auth import role
from service.api.context import RigId
from service.api.schemas import MAX_ROBOT_TIME_S, MIN_ROBOT_TIME_S
from service.errors import (
    BadInput,
    CalwatchError,
    PayloadTooLarge,
    Unavailable,
    UnsupportedMediaType,
)

router = APIRouter(prefix="/v1/rigs/{rig}", tags=["ingest"])

_EPISODE = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")
_META_KEYS = {"camera_id", "timestamp", "episode_id", "frame_id"}
_META_MAX_BYTES = 64 * 1024
_MAX_PARTS = 4


class FrameAckLike(Protocol):
    @property
    def frame_id(self) -> str: ...
    @property
    def status(self) -> str: ...


class Ingest(Protocol):
    """What the frames endpoint needs of the daemon's pipeline."""

    def accept(
        self, rig_id: str, meta: Any, data: bytes, *, screened: bool = False
    ) -> FrameAckLike: ...

    def meta(
        self, camera_id: str, timestamp: float, episode_id: str | None, frame_id: str | None
    ) -> Any: ...


def ingest_of(request: Request) -> Ingest:
    ing: Ingest | None = getattr(request.app.state, "ingest", None)
    if ing is None:
        raise Unavailable("frame ingest is not running in this process (start calwatch serve)")
    return ing


def _limit(request: Request) -> int:
    limit: int = request.app.state.ctx.settings.ingest.max_body_bytes
    return limit


def _too_large(limit: int) -> PayloadTooLarge:
    return PayloadTooLarge(
        f"the request body exceeds {limit} bytes (ingest.max_body_bytes); send one frame of "
        "at most that size per request",
        details={"max_body_bytes": limit},
    )


class _Parts:
    """The parts of a multipart body by name, fed chunk by chunk to python-multipart's parser.

    Starlette's form parser would copy each part through a ``SpooledTemporaryFile`` (a real
    file past 1 MB) and an ``UploadFile``; a frame's two parts are simply collected here.
    """

    def __init__(self, content_type: str) -> None:
        _, params = parse_options_header(content_type)
        boundary = params.get(b"boundary")
        if not boundary:
            raise BadInput(
                "the multipart body has no boundary (Content-Type: multipart/form-data; "
                "boundary=...); let the HTTP client build the form"
            )
        self.parts: list[tuple[str | None, list[bytes]]] = []  # (name, chunks)
        self._header = bytearray()
        self._value = bytearray()
        self._open = False  # a part began and has not ended
        self._ended = False  # the closing boundary was read
        try:
            self._parser = MultipartParser(
                boundary,
                {
                    "on_part_begin": self._part_begin,
                    "on_header_field": self._header_field,
                    "on_header_value": self._header_value,
                    "on_header_end": self._header_end,
                    "on_part_data": self._part_data,
                    "on_part_end": self._part_end,
                    "on_end": self._end,
                },
            )
        except FormParserError as e:  # e.g. a boundary longer than the parser takes
            raise _unreadable(str(e)) from None

    def feed(self, chunk: bytes) -> None:
        try:
            self._parser.write(chunk)
        except FormParserError as e:
            raise _unreadable(str(e)) from None

    def finish(self) -> dict[str, list[bytes]]:
        try:
            self._parser.finalize()
        except FormParserError as e:
            raise _unreadable(str(e)) from None
        if self._open or not self._ended:
            raise _unreadable("it ends before its closing boundary: the upload was cut off")
        out: dict[str, list[bytes]] = {}
        for name, chunks in self.parts:
            if name is not None:
                out.setdefault(name, []).append(chunks[0] if len(chunks) == 1 else b"".join(chunks))
        return out

    def _part_begin(self) -> None:
        if len(self.parts) >= _MAX_PARTS:
            raise BadInput("the multipart body has too many parts; send meta and image only")
        self.parts.append((None, []))
        self._open = True

    def _part_end(self) -> None:
        self._open = False

    def _end(self) -> None:
        self._ended = True

    def _header_field(self, data: bytes, start: int, end: int) -> None:
        self._header += data[start:end]

    def _header_value(self, data: bytes, start: int, end: int) -> None:
        self._value += data[start:end]

    def _header_end(self) -> None:
        if bytes(self._header).lower() == b"content-disposition":
            _, params = parse_options_header(bytes(self._value))
            name = params.get(b"name")
            if name is not None:
                self.parts[-1] = (name.decode("utf-8", errors="replace"), self.parts[-1][1])
        self._header.clear()
        self._value.clear()

    def _part_data(self, data: bytes, start: int, end: int) -> None:
        name, chunks = self.parts[-1]
        chunks.append(data[start:end])
        if name == "meta" and sum(map(len, chunks)) > _META_MAX_BYTES:
            raise BadInput(f"the meta part exceeds {_META_MAX_BYTES} bytes; send a small JSON")


def _unreadable(why: str) -> BadInput:
    return BadInput(f"the multipart body cannot be read ({why}); send parts meta and image")


def _parse_meta(raw: str | bytes) -> dict[str, Any]:
    try:
        meta = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as e:
        raise BadInput(f"the meta part is not valid JSON ({e}); send a JSON object") from None
    if not isinstance(meta, dict):
        raise BadInput("the meta part must be a JSON object with camera_id and timestamp")
    extra = sorted(set(meta) - _META_KEYS)
    if extra:
        raise BadInput(
            f"meta has unknown keys {extra}; it takes {sorted(_META_KEYS)}",
            details={"unknown": extra},
        )
    cam = meta.get("camera_id")
    if not isinstance(cam, str) or not cam:
        raise BadInput("meta.camera_id must be the id of one of the rig's cameras")
    ts = meta.get("timestamp")
    if (
        isinstance(ts, bool)
        or not isinstance(ts, int | float)
        or not math.isfinite(ts)
        or not MIN_ROBOT_TIME_S <= ts <= MAX_ROBOT_TIME_S
    ):
        raise BadInput(
            f"meta.timestamp must be a number of seconds in robot time, from "
            f"{MIN_ROBOT_TIME_S:g} to {MAX_ROBOT_TIME_S:g}",
            details={"timestamp": str(ts)},
        )
    ep = meta.get("episode_id")
    if ep is not None and (not isinstance(ep, str) or not _EPISODE.match(ep)):
        raise BadInput(f"meta.episode_id must match {_EPISODE.pattern}")
    fid = meta.get("frame_id")
    if fid is not None and (not isinstance(fid, str) or not _EPISODE.match(fid)):
        raise BadInput(f"meta.frame_id must match {_EPISODE.pattern} (an idempotency key)")
    return {"camera_id": cam, "timestamp": float(ts), "episode_id": ep, "frame_id": fid}


@router.post(
    "/frames",
    status_code=202,
    **role("ingest"),
    responses={
        413: {"description": "body or image too large"},
        415: {"description": "not multipart, or an image that is neither PNG nor JPEG"},
        429: {"description": "the detection queue is full (Retry-After)"},
        507: {"description": "the spool's disk is full"},
    },
)
async def post_frame(request: Request, rig: RigId) -> JSONResponse:
    """One camera frame: multipart ``meta`` (JSON) and ``image`` (PNG or JPEG).

    ``meta``: ``camera_id``, ``timestamp`` (robot time, s), optional ``episode_id`` (else the
    episode recording at that time) and ``frame_id`` (an idempotency key). Answers
    ``{"frame_id", "status": "queued" | "sampled_out"}``.
    """
    ingest = ingest_of(request)
    ctype = request.headers.get("content-type", "")
    if not ctype.lower().startswith("multipart/form-data"):
        raise UnsupportedMediaType(
            "send the frame as multipart/form-data with parts meta (JSON) and image",
            details={"content_type": ctype},
        )
    limit = _limit(request)
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise _too_large(limit)

    async def body() -> AsyncGenerator[bytes, None]:
        n = 0
        async for chunk in request.stream():
            n += len(chunk)
            if n > limit:
                raise _too_large(limit)
            yield chunk

    parts = _Parts(ctype)
    async for chunk in body():
        parts.feed(chunk)
    form = parts.finish()
    if "meta" not in form:
        raise BadInput("the meta part is missing (JSON: camera_id, timestamp, ...)")
    if "image" not in form:
        raise BadInput("the image part is missing (a PNG or JPEG file)")
    if len(form["image"]) > 1 or len(form["meta"]) > 1:
        raise BadInput("send one meta part and one image part per request")
    meta = _parse_meta(form["meta"][0])
    data = form["image"][0]
    if not data:
        raise BadInput("the image part is empty; send the encoded PNG or JPEG bytes")
    # here: the daemon package imports the API
    from service.daemon.images import screen_frame
    from service.daemon.metrics import count_frame

    settings = request.app.state.ctx.settings
    rig_cfg = settings.rig(rig)
    cam_cfg = rig_cfg.camera(meta["camera_id"]) if rig_cfg is not None else None
    frame_meta = ingest.meta(
        meta["camera_id"], meta["timestamp"], meta["episode_id"], meta["frame_id"]
    )

    def take() -> FrameAckLike:
        if cam_cfg is not None:  # else the pipeline answers 404 naming the cameras
            # before the sampling decision: a corrupt or mis-sized frame is 422 either way
            screen_frame(
                data,
                width=cam_cfg.width,
                height=cam_cfg.height,
                max_side_px=settings.ingest.max_image_side_px,
            )
        # screened: the structure check above is the only one this frame needs
        return ingest.accept(rig, frame_meta, data, screened=cam_cfg is not None)

    try:
        ack = await run_in_threadpool(take)
    except CalwatchError:
        # labels only for configured cameras: a client's made-up ids must not grow the series
        if cam_cfg is not None:
            count_frame(rig, meta["camera_id"], "rejected")
        raise
    count_frame(rig, meta["camera_id"], ack.status)
    return JSONResponse({"frame_id": ack.frame_id, "status": ack.status}, status_code=202)
