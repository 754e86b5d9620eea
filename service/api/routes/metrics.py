"""Prometheus ``/metrics``: open where ``metrics.public: true``, else the read role.

The exposition itself is built by the daemon (``service.daemon.metrics``) and handed to the app
as ``app.state.metrics_render`` (a callable returning the text format); an app built without
the daemon answers 503.
"""

from __future__ import annotations

from collections.abc import Callable

from fastapi import APIRouter, Depends, Request, Response
from fastapi.security import HTTPAuthorizationCredentials
from prometheus_client import CONTENT_TYPE_LATEST

from service.api.auth import Requires, _bearer
from service.api.context import Ctx
from service.errors import Unavailable

router = APIRouter(tags=["metrics"])


def metrics_access(
    request: Request,
    ctx: Ctx,
    credentials: HTTPAuthorizationCredentials | None = Depends(_bearer),
) -> None:
    """Open when ``metrics.public`` is true; otherwise a read token is required."""
    if not ctx.settings.metrics.public:
        Requires("read")(request, credentials)


@router.get(
    "/metrics",
    dependencies=[Depends(metrics_access)],
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "text exposition"}},
    openapi_extra={"x-required-role": "read (none where metrics.public: true)"},
)
def metrics(request: Request) -> Response:
    """Prometheus text exposition: ingest, detection, drift, alerts, recalibration gauges."""
    render: Callable[[], bytes] | None = getattr(request.app.state, "metrics_render", None)
    if render is None:
        raise Unavailable("metrics are not wired in this app (it was built without the daemon)")
    return Response(content=render(), media_type=CONTENT_TYPE_LATEST)
