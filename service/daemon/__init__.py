"""Wiring: app factory, worker pool, scheduler, lifecycle.

:func:`build` turns one :class:`~service.config.Settings` into a running :class:`Daemon`:
connect, migrate, sync rigs, create the app. :func:`serve` runs it under uvicorn.
"""

from service.daemon.composition import (
    Daemon,
    build,
    build_from_file,
    open_database,
    rig_record,
    serve,
)

__all__ = ["Daemon", "build", "build_from_file", "open_database", "rig_record", "serve"]
