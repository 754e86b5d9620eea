"""One place that turns every error into API.md's error body: ``{"error": {code, message, details}}``."""

from __future__ import annotations

import json
import logging
import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.config import INVALID_POSE
from service.errors import CalwatchError, QueueFull

log = logging.getLogger("calwatch.api")

_HTTP_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    413: "payload_too_large",
    415: "unsupported_media_type",
    429: "too_many_requests",
}


def error_body(code: str, message: str, details: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"error": {"code": code, "message": message, "details": details or {}}}


def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def install(app: FastAPI) -> None:
    """Register the handlers: Calwatch errors, request validation, HTTP errors, the rest."""

    @app.exception_handler(CalwatchError)
    async def _calwatch(_req: Request, exc: CalwatchError) -> JSONResponse:
        headers = {}
        if isinstance(exc, QueueFull):
            headers["Retry-After"] = str(max(1, round(exc.retry_after_s)))
        if exc.http_status >= 500:
            log.error("%s: %s", exc.code, exc.message)
        return JSONResponse(
            error_body(exc.code, exc.message, _safe(exc.details)),
            status_code=exc.http_status,
            headers=headers or None,
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(_req: Request, exc: RequestValidationError) -> JSONResponse:
        errors = list(exc.errors())
        if any(e.get("type") == "json_invalid" for e in errors):
            e = next(e for e in errors if e.get("type") == "json_invalid")
            msg = e.get("ctx", {}).get("error", "could not parse it")
            return JSONResponse(
                error_body(
                    "malformed_json",
                    f"the request body is not valid JSON ({msg}); send one JSON object",
                ),
                status_code=400,
            )
        listed = [
            {"loc": _loc(tuple(e.get("loc", ()))), "msg": str(e.get("msg")), "type": e.get("type")}
            for e in errors
        ]
        code = "invalid_pose" if all(e["type"] == INVALID_POSE for e in listed) else "bad_input"
        first = listed[0] if listed else {"loc": "request", "msg": "invalid"}
        more = f" (and {len(listed) - 1} more)" if len(listed) > 1 else ""
        return JSONResponse(
            error_body(code, f"{first['loc']}: {first['msg']}{more}", {"errors": listed}),
            status_code=422,
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(_req: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, "http_error")
        message = str(exc.detail) if exc.detail else code.replace("_", " ")
        if exc.status_code == 404:
            message = "no such endpoint; see /docs for the API"
        details = getattr(exc, "details", None)  # e.g. the guard's 413 names its limit
        return JSONResponse(
            error_body(code, message, _safe(details) if isinstance(details, dict) else None),
            status_code=exc.status_code,
            headers=exc.headers,
        )

    @app.exception_handler(Exception)
    async def _unexpected(_req: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error", exc_info=exc)
        return JSONResponse(
            error_body("internal_error", "an unexpected error; the service log has the details"),
            status_code=500,
        )


def _safe(details: dict[str, Any]) -> dict[str, Any]:
    """Details as JSON can carry them (no NaN, no objects)."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if v is None or isinstance(v, (str, int, float, bool)):
            return v
        return str(v)

    out = clean(details)
    json.dumps(out, allow_nan=False)
    return dict(out)
