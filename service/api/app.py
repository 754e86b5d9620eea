"""The app factory: routers, error handlers and auth over one database and one settings object."""

from __future__ import annotations

from fastapi import FastAPI

from service.api import errors
from service.api.auth import Authenticator
from service.api.context import ApiContext
from service.api.export import ExportWatcher
from service.api.guard import RequestGuard
from service.api.jobs import IntrinsicsJobs
from service.api.logs import redact_access_log
from service.api.routes import alerts as alert_routes
from service.api.routes import (
    calibrations,
    drift,
    episodes,
    frames,
    health,
    intrinsics,
    jobs,
    pages,
    recalibrations,
    reports,
    rigs,
    robot_states,
)
from service.api.routes import gate as gate_routes
from service.api.routes import metrics as metrics_routes
from service.api.routes import sinks as sink_routes
from service.config import Settings
from service.storage import Database, head_revision

DESCRIPTION = """Calwatch keeps the cameras of robot data-collection rigs calibrated and says,
for every recorded episode, which calibration was active. Send `Authorization: Bearer <token>`;
roles: read < ingest < admin (each route's `x-required-role`). Errors are
`{"error": {"code", "message", "details"}}`."""


def create_app(*, settings: Settings, db: Database) -> FastAPI:
    """The HTTP API over ``db``; the caller has migrated it and synced the rigs."""
    app = FastAPI(title="Calwatch", version="0.1.0", description=DESCRIPTION)
    app.state.ctx = ApiContext(db=db, settings=settings, head_revision=head_revision())
    app.state.authenticator = Authenticator(settings.auth.tokens)
    errors.install(app)
    # token, media type and body limit before any route reads a body; the pages' headers
    app.add_middleware(
        RequestGuard,
        settings=settings,
        routes=app.router.routes,
        auth=app.state.authenticator,
    )
    redact_access_log()
    app.router.on_startup.append(redact_access_log)  # again after uvicorn set up its loggers
    # The ingest routes first: a request is matched against the routes in order, and frames
    # arrive at hundreds a second (no path of another route overlaps theirs).
    app.include_router(frames.router)
    app.include_router(robot_states.router)
    app.include_router(health.router)
    app.include_router(metrics_routes.router(public=settings.metrics.public))
    app.include_router(pages.router)
    app.include_router(rigs.router)
    app.include_router(calibrations.router)
    app.include_router(episodes.router)
    app.include_router(gate_routes.router)
    app.include_router(sink_routes.router)
    app.include_router(alert_routes.router)
    app.include_router(drift.router)
    app.include_router(reports.router)
    app.include_router(intrinsics.router)
    app.include_router(jobs.router)
    app.include_router(recalibrations.router)
    app.state.jobs = IntrinsicsJobs(db=db, settings=settings)
    app.router.on_startup.append(app.state.jobs.resume)
    app.router.on_shutdown.append(app.state.jobs.close)
    if settings.export_dir:
        exporter = ExportWatcher(
            db=db, rig_ids=[r.id for r in settings.rigs], out_dir=settings.export_dir
        )
        app.state.exporter = exporter
        app.router.on_startup.append(exporter.start)
        app.router.on_shutdown.append(exporter.close)
    return app
