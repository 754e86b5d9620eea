"""Prometheus ``/metrics``: open where ``metrics.public: true``, else the read role.

The exposition itself is built by the daemon (``service.daemon.metrics``) and handed to the app
as ``app.state.metrics_render`` (a callable returning the text format); an app built without
the daemon answers 503.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST

from service.api.auth import role
from service.errors import Unavailable


def router(*, public: bool) -> APIRouter:
    """The ``/metrics`` route, open when ``public`` (the settings' ``metrics.public``)."""
    r = APIRouter(tags=["metrics"])
    access: dict[str, Any] = {} if public else role("read")

    @r.get(
        "/metrics",
        response_class=Response,
        responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "text format"}},
        **access,
    )
    def metrics(request: Request) -> Response:
        """Prometheus text exposition: ingest, detection, drift, alerts, recalibration gauges."""
        render: Callable[[], bytes] | None = getattr(request.app.state, "metrics_render", None)
        if render is None:
            raise Unavailable("metrics are not wired in this app (built without the daemon)")
        return Response(content=render(), media_type=CONTENT_TYPE_LATEST)

    return r
