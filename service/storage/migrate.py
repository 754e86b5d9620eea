"""Alembic migrations, run from code: at daemon start and by ``calwatch db upgrade``.

The scripts live in ``migrations/`` at the project root (beside ``alembic.ini``), or wherever
``CALWATCH_MIGRATIONS_DIR`` points. One history serves SQLite and PostgreSQL (batch mode).
"""

from __future__ import annotations

import os
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, text

from service.errors import Unavailable

MIGRATIONS_DIR_ENV = "CALWATCH_MIGRATIONS_DIR"
#: Serialises daemons that start together against one PostgreSQL database.
_PG_MIGRATION_LOCK = 0x0CA1_3A7C


def migrations_dir() -> Path:
    """Where the migration scripts are: the env override, the project root, or the CWD."""
    candidates = []
    if os.environ.get(MIGRATIONS_DIR_ENV):
        candidates.append(Path(os.environ[MIGRATIONS_DIR_ENV]))
    candidates += [Path(__file__).resolve().parents[2] / "migrations", Path.cwd() / "migrations"]
    for c in candidates:
        if (c / "env.py").is_file():
            return c
    raise Unavailable(
        "cannot find the migration scripts (migrations/env.py); run from the project directory "
        f"or set {MIGRATIONS_DIR_ENV}",
        details={"searched": [str(c) for c in candidates]},
    )


def alembic_config() -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    return cfg


def head_revision() -> str:
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert head is not None, "the migration history is empty"
    return head


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def at_head(engine: Engine) -> bool:
    return current_revision(engine) == head_revision()


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Apply pending migrations up to ``revision`` in one transaction."""
    _run(engine, "upgrade", revision)


def downgrade(engine: Engine, revision: str = "base") -> None:
    """Undo migrations down to ``revision`` (``base``: an empty database)."""
    _run(engine, "downgrade", revision)


def _run(engine: Engine, direction: str, revision: str) -> None:
    cfg = alembic_config()
    with engine.execution_options(calwatch_write=True).begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _PG_MIGRATION_LOCK})
        cfg.attributes["connection"] = conn
        if direction == "upgrade":
            command.upgrade(cfg, revision)
        else:
            command.downgrade(cfg, revision)
