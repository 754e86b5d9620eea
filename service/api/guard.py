"""What every request meets before its route: token, media type, body limit, NUL; page headers.

FastAPI reads (and parses) a JSON body before it solves a route's dependencies, so a token
check in a dependency comes after the whole body is in memory. This ASGI middleware finds the
route first and answers, without reading a byte of the body:

- 401/403 when the route needs a role (``x-required-role``) and the ``Authorization`` header
  does not carry it (bodies are never authorised by the cookie);
- 415 when a JSON route gets a body that is not ``application/json`` (or ``+json``, or a
  type the route's OpenAPI ``requestBody`` declares, as the import's camera files);
- 413 when ``Content-Length`` exceeds the route's limit, or, for a body without one, as soon as
  the bytes read pass it: ``ingest.max_body_bytes`` for frames, ``ingest.max_upload_bytes``
  for an intrinsics upload, ``ingest.max_json_body_bytes`` (16 MiB) for every other route;
- 422 when the path or query string holds a NUL (``%00``): PostgreSQL refuses NUL in text,
  and no id, kind or name of Calwatch contains one.

HTML responses get ``Content-Security-Policy`` (no script at all; each inline ``<style>``
element and ``style`` attribute allowed by its SHA-256), ``X-Frame-Options: DENY``,
``Referrer-Policy: no-referrer``; every response gets ``X-Content-Type-Options: nosniff``.
FastAPI's own ``/docs`` and ``/redoc`` load Swagger UI and ReDoc from a CDN and keep no CSP.
"""

from __future__ import annotations

import base64
import hashlib
import html
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from fastapi.routing import APIRoute
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.auth import ROLE_RANK, Authenticator, bearer_token
from service.config import Settings

BODY_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
FRAMES_PATH = "/v1/rigs/{rig}/frames"
INTRINSICS_PATH = "/v1/rigs/{rig}/cameras/{cam}/intrinsics"
#: HTML of FastAPI's API docs: scripts and styles from a CDN, so no CSP of ours.
DOCS_PATHS = frozenset({"/docs", "/redoc", "/docs/oauth2-redirect"})
#: Above this many distinct inline style attributes a page gets ``'unsafe-inline'`` for them.
MAX_STYLE_ATTR_HASHES = 200

_STYLE_ELEMENT = re.compile(rb"<style\b[^>]*>(.*?)</style>", re.S | re.I)
_SCRIPT_ELEMENT = re.compile(rb"<script\b[^>]*>(.*?)</script>", re.S | re.I)
_STYLE_ATTR = re.compile(rb"""\sstyle\s*=\s*(?:"([^"]*)"|'([^']*)')""", re.I)


class BodyTooLarge(HTTPException):
    """413 while a body streams in (an ``HTTPException``: FastAPI passes it through as is)."""

    def __init__(self, limit: int, key: str) -> None:
        super().__init__(
            status_code=413,
            detail=f"the request body exceeds {limit} bytes ({key}); send a smaller one",
        )
        self.details = {"max_body_bytes": limit, "key": key}


@dataclass(frozen=True, slots=True, kw_only=True)
class _Rule:
    role: str | None  # read | ingest | admin, or None: open
    json_body: bool
    limit: int
    limit_key: str
    #: media types the route declares beside JSON (its OpenAPI ``requestBody``)
    also_takes: frozenset[str] = frozenset()


def _error(status: int, code: str, message: str, details: dict[str, Any] | None = None) -> Any:
    return JSONResponse(
        {"error": {"code": code, "message": message, "details": details or {}}},
        status_code=status,
    )


def _is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (
        media.startswith("application/") and media.endswith("+json")
    )


def _has_body(headers: Headers) -> bool:
    length = headers.get("content-length")
    if length is not None:
        return length.strip() not in ("", "0")
    return "transfer-encoding" in headers


class RequestGuard:
    """The middleware of the module docstring, over the app's routes."""

    def __init__(
        self, app: ASGIApp, *, settings: Settings, routes: list[BaseRoute], auth: Authenticator
    ) -> None:
        self.app = app
        self._routes = routes  # the app's live list: routes included later are seen
        self._auth = auth
        ing = settings.ingest
        self._limits = {
            FRAMES_PATH: (ing.max_body_bytes, "ingest.max_body_bytes"),
            INTRINSICS_PATH: (ing.max_upload_bytes, "ingest.max_upload_bytes"),
        }
        self._json_limit = (ing.max_json_body_bytes, "ingest.max_json_body_bytes")
        self._rules: dict[int, _Rule] = {}
        self._leaf_routes: list[BaseRoute] | None = None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        if b"%00" in scope.get("query_string", b"") or "\x00" in scope.get("path", ""):
            await _error(
                422,
                "bad_input",
                "the path or query string holds a NUL character (%00); ids, kinds and names "
                "never contain one",
            )(scope, receive, send)
            return
        send = _with_security_headers(scope, send)
        if scope["method"] not in BODY_METHODS:
            await self.app(scope, receive, send)
            return
        rule = self._rule(scope)
        headers = Headers(scope=scope)
        if rule.role is not None:
            refusal = self._refuse(headers, rule.role)
            if refusal is not None:
                await refusal(scope, receive, send)
                return
        if rule.json_body and _has_body(headers):
            ctype = headers.get("content-type", "")
            media = ctype.split(";", 1)[0].strip().lower()
            if not _is_json(ctype) and media not in rule.also_takes:
                await _error(
                    415,
                    "unsupported_media_type",
                    f"send the body as JSON with Content-Type: application/json, not "
                    f"{ctype or 'no Content-Type'}",
                    {"content_type": ctype},
                )(scope, receive, send)
                return
        limit, key = rule.limit, rule.limit_key
        declared = headers.get("content-length", "")
        if declared.isdigit() and int(declared) > limit:
            exc = BodyTooLarge(limit, key)
            await _error(413, "payload_too_large", str(exc.detail), exc.details)(
                scope, receive, send
            )
            return
        await self.app(scope, _limited(receive, limit, key), send)

    def _refuse(self, headers: Headers, need: str) -> Any:
        token = bearer_token(headers.get("authorization", ""))
        if not token:
            return _error(
                401,
                "unauthorized",
                "this endpoint needs a token: send Authorization: Bearer <token>",
                {"required_role": need},
            )
        who = self._auth.identify(token)
        if who is None:
            return _error(401, "unauthorized", "the token is not one this service knows")
        if ROLE_RANK[who.role] < ROLE_RANK[need]:
            return _error(
                403,
                "forbidden",
                f"this endpoint needs the {need} role; token {who.name!r} has {who.role}",
                {"required_role": need, "role": who.role},
            )
        return None

    def _rule(self, scope: Scope) -> _Rule:
        if self._leaf_routes is None:  # every router is included before the first request
            self._leaf_routes = list(_leaves(self._routes))
        route = _match(self._leaf_routes, scope)
        if route is None:  # 404/405 from the router; the body is never read
            return _Rule(role=None, json_body=False, limit=self._json_limit[0], limit_key="")
        rule = self._rules.get(id(route))
        if rule is None:
            rule = self._rules[id(route)] = self._rule_of(route)
        return rule

    def _rule_of(self, route: BaseRoute) -> _Rule:
        path = getattr(route, "path", "")
        limit, key = self._limits.get(path, self._json_limit)
        need: str | None = None
        json_body = False
        also: frozenset[str] = frozenset()
        if isinstance(route, APIRoute):
            extra = route.openapi_extra or {}
            declared = extra.get("x-required-role")
            need = declared if declared in ROLE_RANK else None
            content = (extra.get("requestBody") or {}).get("content") or {}
            also = frozenset(str(k).lower() for k in content)
            body = route.body_field
            # A route that declares its own request media types (the calibration import takes
            # camera files: YAML, XML, text) reads them itself.
            own_types = ((route.openapi_extra or {}).get("requestBody") or {}).get("content")
            json_body = (
                body is not None
                and not own_types
                and type(body.field_info).__name__ not in ("Form", "File")
            )
        return _Rule(role=need, json_body=json_body, limit=limit, limit_key=key, also_takes=also)


def _leaves(routes: Iterable[BaseRoute]) -> Iterator[BaseRoute]:
    """The routes in matching order, with included routers' routes in their place."""
    for route in routes:
        inner = getattr(route, "original_router", None)  # FastAPI's included router
        if inner is not None:
            yield from _leaves(inner.routes)
        else:
            yield route


def _match(routes: Iterable[BaseRoute], scope: Scope) -> BaseRoute | None:
    probe = {"type": "http", "path": scope["path"], "method": scope["method"], "root_path": ""}
    for route in routes:
        match, _ = route.matches(probe)
        if match is Match.FULL:
            return route
    return None


def _limited(receive: Receive, limit: int, key: str) -> Receive:
    """``receive`` that raises 413 once more than ``limit`` body bytes came in."""
    seen = 0

    async def wrapped() -> Message:
        nonlocal seen
        message = await receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > limit:
                raise BodyTooLarge(limit, key)
        return message

    return wrapped


def _sha256(data: bytes) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(data).digest()).decode("ascii") + "'"


def content_security_policy(page: bytes) -> str:
    """The CSP of one HTML page: nothing but itself, its inline styles by hash, no script."""
    elements = sorted({_sha256(m.group(1)) for m in _STYLE_ELEMENT.finditer(page)})
    scripts = sorted({_sha256(m.group(1)) for m in _SCRIPT_ELEMENT.finditer(page)})
    attrs = {
        _sha256(html.unescape((m.group(1) or m.group(2) or b"").decode("utf-8")).encode("utf-8"))
        for m in _STYLE_ATTR.finditer(page)
    }
    if len(attrs) > MAX_STYLE_ATTR_HASHES:
        attr_src = "'unsafe-inline'"
    else:
        attr_src = " ".join(["'unsafe-hashes'", *sorted(attrs)]) if attrs else "'none'"
    return "; ".join(
        [
            "default-src 'none'",
            "script-src " + (" ".join(scripts) if scripts else "'none'"),
            "style-src-elem " + (" ".join(elements) if elements else "'none'"),
            "style-src-attr " + attr_src,
            "img-src 'self' data:",
            "form-action 'self'",
            "frame-ancestors 'none'",
            "base-uri 'none'",
        ]
    )


def _with_security_headers(scope: Scope, send: Send) -> Send:
    """``send`` that adds nosniff to every response and the page headers to HTML ones."""
    docs = scope.get("path", "") in DOCS_PATHS
    start: Message | None = None
    chunks: list[bytes] = []

    async def wrapped(message: Message) -> None:
        nonlocal start
        if message["type"] == "http.response.start":
            raw = list(message.get("headers", []))
            raw.append((b"x-content-type-options", b"nosniff"))
            message = {**message, "headers": raw}
            ctype = Headers(raw=raw).get("content-type", "")
            if ctype.startswith("text/html"):
                raw += [(b"x-frame-options", b"DENY"), (b"referrer-policy", b"no-referrer")]
                if not docs:
                    start = message  # held until the whole page is known, to hash its styles
                    return
            await send(message)
            return
        if start is not None and message["type"] == "http.response.body":
            chunks.append(message.get("body", b""))
            if message.get("more_body", False):
                return
            page = b"".join(chunks)
            raw = [
                (k, v)
                for k, v in start["headers"]
                if k.lower() not in (b"content-length", b"content-security-policy")
            ]
            raw += [
                (b"content-security-policy", content_security_policy(page).encode("ascii")),
                (b"content-length", str(len(page)).encode("ascii")),
            ]
            await send({**start, "headers": raw})
            start = None
            await send({"type": "http.response.body", "body": page, "more_body": False})
            return
        await send(message)

    return wrapped
