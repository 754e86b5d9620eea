"""Persistence: SQLAlchemy models, repositories and units of work, on SQLite or PostgreSQL.

Others import from here: :class:`Database` (``read()`` / ``write()`` units of work), the
records repositories return, and the migration entry points.
"""

from service.storage.db import Database, make_engine
from service.storage.migrate import at_head, current_revision, downgrade, head_revision, upgrade
from service.storage.records import (
    CameraRecord,
    EpisodeRecord,
    EpisodeStart,
    MetricRecord,
    RigRecord,
    VersionRecord,
)
from service.storage.uow import UnitOfWork

__all__ = [
    "CameraRecord",
    "Database",
    "EpisodeRecord",
    "EpisodeStart",
    "MetricRecord",
    "RigRecord",
    "UnitOfWork",
    "VersionRecord",
    "at_head",
    "current_revision",
    "downgrade",
    "head_revision",
    "make_engine",
    "upgrade",
]
