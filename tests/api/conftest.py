"""The example rig's daemon on a fresh database, and tokens for each role."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from api_helpers import EXAMPLE
from fastapi.testclient import TestClient

from service.config import Settings, load_settings
from service.daemon import Daemon, build


def example_settings(db_url: str, tmp_path: Path) -> Settings:
    s = load_settings(EXAMPLE, {})
    return s.model_copy(update={"database_url": db_url, "spool_dir": str(tmp_path / "spool")})


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path}/api.db"


def _daemon(url: str, tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    d = build(example_settings(url, tmp_path), clock=clock)
    try:
        yield d
    finally:
        d.close()


@pytest.fixture
def daemon(sqlite_url: str, tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    """The daemon on SQLite (most API tests are about HTTP, not the database)."""
    yield from _daemon(sqlite_url, tmp_path, clock)


@pytest.fixture
def daemon_any_db(db_url: str, tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    """The daemon on SQLite and on PostgreSQL."""
    yield from _daemon(db_url, tmp_path, clock)


@pytest.fixture
def client(daemon: Daemon) -> Iterator[TestClient]:
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        yield c
