"""The status page at ``/``: server-rendered HTML that reloads itself.

Access: open where ``status_page.public: true``; otherwise a read token, from the
``Authorization`` header, the ``calwatch_token`` cookie, or ``/?token=...`` once (which sets
the cookie, HttpOnly and SameSite=Strict, and redirects to ``/`` so the token leaves the
address bar). Without one the page answers 401 with a form asking for it.
"""

from __future__ import annotations

from functools import lru_cache

import jinja2
from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from service.api.auth import ROLE_RANK, TOKEN_COOKIE, Authenticator
from service.api.context import Ctx
from service.api.pages.view import status_view

router = APIRouter(tags=["pages"])

#: How long a browser keeps the token cookie.
COOKIE_MAX_AGE_S = 30 * 86400


@lru_cache(maxsize=1)
def templates() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.PackageLoader("service.api", "templates"),
        autoescape=jinja2.select_autoescape(["html"]),
        undefined=jinja2.StrictUndefined,
    )


def _login(message: str | None, status_code: int = 401) -> HTMLResponse:
    html = templates().get_template("login.html").render(message=message)
    return HTMLResponse(html, status_code=status_code)


def _bearer(request: Request) -> str:
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    return value.strip() if scheme.lower() == "bearer" else ""


@router.get(
    "/",
    response_class=HTMLResponse,
    openapi_extra={"x-required-role": "read (none where status_page.public: true)"},
    responses={401: {"description": "a form asking for a read token"}},
)
def status_page(
    request: Request,
    ctx: Ctx,
    token: str | None = Query(None, description="a read token, kept as a cookie"),
) -> Response:
    """Every rig's gate, camera health tiles, drift plots, alerts and recalibrations."""
    auth: Authenticator = request.app.state.authenticator
    if token is not None:
        who = auth.identify(token)
        if who is None or ROLE_RANK[who.role] < ROLE_RANK["read"]:
            return _login("That token is not one this service knows.")
        redirect = RedirectResponse("/", status_code=303)
        redirect.set_cookie(
            TOKEN_COOKIE,
            token,
            max_age=COOKIE_MAX_AGE_S,
            httponly=True,
            samesite="strict",
            secure=request.url.scheme == "https",
        )
        return redirect
    if not ctx.settings.status_page.public:
        presented = _bearer(request) or request.cookies.get(TOKEN_COOKIE, "")
        if not presented:
            return _login(None)
        if auth.identify(presented) is None:
            response = _login("The saved token is no longer valid; enter a new one.")
            response.delete_cookie(TOKEN_COOKIE)
            return response
    html = (
        templates()
        .get_template("status.html")
        .render(view=status_view(ctx), refresh_s=ctx.settings.status_page.refresh_s)
    )
    return HTMLResponse(html, headers={"Cache-Control": "no-store"})
