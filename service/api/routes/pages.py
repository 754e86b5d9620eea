"""The status page at ``/``: server-rendered HTML that reloads itself.

Access: open where ``status_page.public: true``; otherwise a read token, from the
``Authorization`` header, the ``calwatch_token`` cookie, or ``/?token=...`` once (which sets
the cookie, HttpOnly and SameSite=Strict, and redirects to ``/`` so the token leaves the
address bar). Without one the page answers 401 with a form asking for it.

The cookie holds only a token of role ``read``: ``?token=`` with an ingest or admin token is
refused (403), since a browser's cookie jar, history and proxies are no place for a token that
moves robots. It lives :data:`COOKIE_MAX_AGE_S` (12 h: one shift) and is renewed on each view,
so a wall display that reloads the page stays signed in while a browser left alone asks again
the next day. It is ``Secure`` when the request came over https (behind a TLS proxy: uvicorn
takes ``X-Forwarded-Proto`` from the proxies in ``FORWARDED_ALLOW_IPS``, default 127.0.0.1)
or when ``public_url`` is https.
"""

from __future__ import annotations

from functools import lru_cache

import jinja2
from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from service.api.auth import TOKEN_COOKIE, Authenticator, bearer_token
from service.api.context import Ctx
from service.api.pages.view import status_view

router = APIRouter(tags=["pages"])

#: How long a browser keeps the token cookie after its last view of the page (one shift).
COOKIE_MAX_AGE_S = 12 * 3600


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


def _set_cookie(response: Response, request: Request, ctx: Ctx, token: str) -> None:
    response.set_cookie(
        TOKEN_COOKIE,
        token,
        max_age=COOKIE_MAX_AGE_S,
        httponly=True,
        samesite="strict",
        secure=request.url.scheme == "https" or ctx.settings.public_url.startswith("https://"),
    )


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
        if who is None:
            return _login("That token is not one this service knows.")
        if who.role != "read":
            return _login(
                f"That is an {who.role} token; this page keeps only a read token in the "
                "browser (calwatch token new --role read).",
                status_code=403,
            )
        redirect = RedirectResponse("/", status_code=303)
        _set_cookie(redirect, request, ctx, token)
        return redirect
    renew: str | None = None
    if not ctx.settings.status_page.public:
        header = bearer_token(request.headers.get("authorization", ""))
        presented = header or request.cookies.get(TOKEN_COOKIE, "")
        if not presented:
            return _login(None)
        who = auth.identify(presented)
        if who is None or (not header and who.role != "read"):
            response = _login("The saved token is no longer valid; enter a read token.")
            response.delete_cookie(TOKEN_COOKIE)
            return response
        renew = None if header else presented
    html = (
        templates()
        .get_template("status.html")
        .render(view=status_view(ctx), refresh_s=ctx.settings.status_page.refresh_s)
    )
    page = HTMLResponse(html, headers={"Cache-Control": "no-store"})
    if renew is not None:
        _set_cookie(page, request, ctx, renew)  # sliding: 12 h after the last view
    return page
