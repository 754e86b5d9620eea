"""API error JSON -> the matching ``service.errors`` exception."""

from __future__ import annotations

import json
from typing import Any

import httpx

from service import errors
from service.errors import CalwatchError


class UnexpectedResponse(CalwatchError):
    """An answer that is not the contract's (no error JSON, or an unknown code)."""

    code = "unexpected_response"
    http_status = 502


def _codes() -> dict[str, type[CalwatchError]]:
    found: dict[str, type[CalwatchError]] = {}
    stack: list[type[CalwatchError]] = [CalwatchError]
    while stack:
        cls = stack.pop()
        found.setdefault(cls.code, cls)
        stack.extend(cls.__subclasses__())
    return found


def error_from_response(response: httpx.Response, call: str) -> CalwatchError:
    """The exception an error response stands for; its message is the API's own."""
    try:
        body = response.json()
    except (json.JSONDecodeError, UnicodeDecodeError):
        body = None
    err = body.get("error") if isinstance(body, dict) else None
    if not (isinstance(err, dict) and isinstance(err.get("code"), str)):
        return UnexpectedResponse(
            f"{call} answered HTTP {response.status_code} without the API's error JSON: "
            f"{response.text[:200]!r}",
            details={"status": response.status_code},
        )
    code: str = err["code"]
    message = str(err.get("message") or f"{call} failed with HTTP {response.status_code}")
    raw_details = err.get("details")
    details: dict[str, Any] = dict(raw_details) if isinstance(raw_details, dict) else {}
    details["status"] = response.status_code
    cls = _codes().get(code)
    if cls is None:
        return UnexpectedResponse(f"{message} ({code})", details={**details, "code": code})
    exc = cls.__new__(cls)
    CalwatchError.__init__(exc, message, details=details)
    if isinstance(exc, errors.QueueFull):
        exc.retry_after_s = _retry_after_s(response, details)
    if isinstance(exc, errors.InvalidConfig):
        exc.key = str(details.get("key", ""))
        exc.why = str(details.get("why", message))
        exc.value = details.get("value")
    return exc


def _retry_after_s(response: httpx.Response, details: dict[str, Any]) -> float:
    header = response.headers.get("retry-after")
    for value in (header, details.get("retry_after_s")):
        try:
            seconds = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            continue
        if seconds >= 0:
            return seconds
    return 1.0
