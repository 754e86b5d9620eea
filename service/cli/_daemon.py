"""Loading a config and opening its database for CLI commands, with one-line failures."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING

from service.cli._common import fail
from service.errors import CalwatchError

if TYPE_CHECKING:
    from service.config import Settings


def settings_or_exit(path: Path) -> Settings:
    """The validated settings of ``path``; exit 2 with the key, value and why otherwise."""
    from service.config import load_settings  # here: ``calwatch --help`` must not load it

    try:
        return load_settings(path, os.environ)
    except CalwatchError as e:
        fail(e.message if e.message.startswith(str(path)) else f"{path}: {e.message}")


def setup_logging() -> None:
    """One line per event on stderr for the daemon's own loggers (uvicorn keeps its own)."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    logging.getLogger("alembic").setLevel(logging.WARNING)


def describe_db_error(url: str, e: Exception) -> str:
    """A one-line reason a database could not be used (no password in it)."""
    safe = url.split("@")[-1] if "@" in url else url
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return f"cannot use the database {safe}: {first}"
