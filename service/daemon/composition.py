"""The composition root: settings load once here, and everything is built from them."""

from __future__ import annotations

import logging
import sqlite3
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from fastapi import FastAPI

from service.alerts.policy import AlertPolicy
from service.api import create_app
from service.config import RigConfig, Settings, load_settings
from service.daemon.alerting import Alerting, build_alerting
from service.daemon.analysis import EpisodeAnalyzer
from service.daemon.pipeline import FrameCollectors, Pipeline
from service.daemon.scheduler import JobScheduler, default_scheduler
from service.recalibration.collector import FrameCollectors as RecalibrationCollectors
from service.recalibration.manager import Recalibrations
from service.storage import CameraRecord, Database, RigRecord, upgrade
from service.storage.spool import Spool

log = logging.getLogger("calwatch.daemon")


@dataclass(frozen=True, slots=True, kw_only=True)
class Daemon:
    """The built service: its settings, database and HTTP app."""

    settings: Settings
    db: Database
    app: FastAPI
    #: the one job scheduler (alert delivery; recalibration adds its cron jobs): started and
    #: stopped with the app
    scheduler: JobScheduler
    alerting: Alerting
    #: the ingest queue and detection pool (started with the app, stopped with it)
    pipeline: Pipeline | None = None

    def close(self) -> None:
        self.scheduler.shutdown()
        self.alerting.close()
        if self.pipeline is not None:
            self.pipeline.stop()
        self.db.dispose()


def rig_record(rig: RigConfig) -> RigRecord:
    """What storage keeps of a configured rig."""
    return RigRecord(
        id=rig.id,
        robot_adapter=rig.robot.adapter,
        cameras=tuple(
            CameraRecord(
                camera_id=c.id,
                serial=c.serial,
                role=c.role,
                parent=c.parent_frame,
                width=c.width,
                height=c.height,
                model=c.model,
            )
            for c in rig.cameras
        ),
    )


#: SQLite releases before this have a rare WAL-reset corruption bug (sqlite.org/wal.html).
SQLITE_WAL_FIXED = (3, 52, 0)


def open_database(settings: Settings, *, clock: Callable[[], float] = time.time) -> Database:
    """Connect, apply pending migrations and sync the configured rigs."""
    db = Database(settings.database_url, clock=clock, alerting=AlertPolicy.from_settings(settings))
    if db.dialect == "sqlite" and sqlite3.sqlite_version_info < SQLITE_WAL_FIXED:
        log.warning(
            "SQLite %s predates the WAL-reset fix of 3.52.0 (a rare corruption under concurrent "
            "checkpoint and write); a fleet or heavy ingest should use PostgreSQL",
            sqlite3.sqlite_version,
        )
    upgrade(db.engine)
    with db.write() as uow:
        uow.rigs.sync([rig_record(r) for r in settings.rigs], now=uow.now())
    return db


def build(
    settings: Settings,
    *,
    clock: Callable[[], float] = time.time,
    scheduler: JobScheduler | None = None,
) -> Daemon:
    """Everything the daemon runs, from one settings object.

    ``scheduler``: default :func:`~service.daemon.scheduler.default_scheduler` (APScheduler on
    the wall clock; on an injected clock, a manual one that runs jobs only when told).
    """
    Path(settings.spool_dir).mkdir(parents=True, exist_ok=True)
    db = open_database(settings, clock=clock)
    app = create_app(settings=settings, db=db)
    jobs = scheduler or default_scheduler(clock)
    alerting = build_alerting(settings, db, jobs, clock=clock)
    alerting.check_coverage([r.id for r in settings.rigs])
    app.state.scheduler = jobs
    app.router.on_startup.append(jobs.start)
    app.router.on_shutdown.append(jobs.shutdown)
    collectors = RecalibrationCollectors()
    pipeline = build_pipeline(settings, db, collectors=collectors)
    app.state.ingest = pipeline
    app.state.collectors = pipeline.collectors
    app.state.on_episode_ended = pipeline.episode_ended  # caches it closed, then notifies
    app.router.on_startup.append(pipeline.start)
    app.router.on_shutdown.append(pipeline.stop)
    app.state.metrics_render = metrics_exposition(settings, db, pipeline)
    # recalibration: runs a crash left mid-way end interrupted (stop sent); drift and cron jobs
    recalibrations = Recalibrations.from_settings(settings, db, collectors)
    recalibrations.recover()
    recalibrations.install(jobs)
    app.state.recalibrations = recalibrations
    log.info("calwatch ready: %d rig(s) on %s", len(settings.rigs), db.dialect)
    return Daemon(
        settings=settings,
        db=db,
        app=app,
        scheduler=jobs,
        alerting=alerting,
        pipeline=pipeline,
    )


def metrics_exposition(
    settings: Settings, db: Database, pipeline: Pipeline | None
) -> Callable[[], bytes]:
    """What ``/metrics`` answers: the instruments and this daemon's storage gauges."""
    from service.api import gate
    from service.daemon import metrics

    def gate_open(rig_id: str) -> bool | None:
        with db.read() as uow:
            return gate.check(uow, settings, rig_id).ok

    storage = metrics.StorageCollector(
        db,
        lambda: [r.id for r in settings.rigs],
        queue_depth=None if pipeline is None else (lambda: (pipeline.pending, pipeline.capacity)),
        gate_open=gate_open,
    )
    registry = metrics.exposition_registry(storage)
    return lambda: metrics.render(registry)


def build_pipeline(
    settings: Settings, db: Database, *, collectors: FrameCollectors | None = None
) -> Pipeline:
    """The spool, the episode analyzer and the ingest pipeline over ``db`` (not started)."""
    spool = Spool(settings.spool_dir, min_free_bytes=settings.ingest.min_free_bytes)
    analyzer = EpisodeAnalyzer(settings=settings, db=db, spool=spool)
    return Pipeline(settings=settings, db=db, spool=spool, analyzer=analyzer, collectors=collectors)


def build_from_file(
    path: str | Path, env: Mapping[str, str], *, clock: Callable[[], float] = time.time
) -> Daemon:
    return build(load_settings(path, env), clock=clock)


def serve(
    daemon: Daemon,
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    access_log: bool = False,
    lifespan: bool = True,
) -> None:
    """Run the daemon under uvicorn until interrupted (one worker: the scheduler runs once).

    No access log by default: frames arrive at hundreds a second and are counted in
    ``/metrics``; errors are logged either way. ``lifespan=False`` serves the API without
    starting the detection pool and the scheduler (the ingest benchmark's baseline).
    """
    import uvicorn

    try:
        uvicorn.run(
            daemon.app,
            host=host,
            port=port,
            log_level="info",
            access_log=access_log,
            lifespan="on" if lifespan else "off",
        )
    finally:
        daemon.close()
