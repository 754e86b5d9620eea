"""Fixtures shared by every test folder.

``db_url``: the URL of a fresh, empty database, parametrized over ``sqlite`` (a file in the
test's tmp_path) and ``postgresql`` (a fresh schema inside a database created for this test
run on the local server at 127.0.0.1:5432, user postgres, trust auth). The PostgreSQL case is
skipped cleanly when the server does not answer; set ``CALWATCH_TEST_PG`` to another server
URL (``postgresql+psycopg://user@host:port/dbname``) to use it instead. Nothing is migrated:
call ``service.storage.upgrade(engine)`` yourself, or use ``migrated_db``.

``migrated_db``: a :class:`service.storage.Database` on ``db_url`` at schema head, with an
injected clock (``db.clock`` is a :class:`FakeClock`; advance it with ``.advance(s)``).

Every test run creates its own PostgreSQL database (``calwatch_test_<pid>_<random>``) and
drops it at the end, so engineers running the suite at the same time never collide.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator

import pytest

PG_ADMIN_URL = os.environ.get(
    "CALWATCH_TEST_PG", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


class FakeClock:
    """Unix seconds that move only when told (no test sleeps on the wall clock)."""

    def __init__(self, t: float = 1_765_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt_s: float) -> float:
        self.t += dt_s
        return self.t


def _pg_conninfo(url: str) -> str:
    return url.replace("postgresql+psycopg://", "postgresql://", 1)


@pytest.fixture(scope="session")
def pg_database() -> Iterator[str | None]:
    """A PostgreSQL database for this test run (its SQLAlchemy URL), or None if none answers."""
    try:
        import psycopg

        admin = psycopg.connect(_pg_conninfo(PG_ADMIN_URL), autocommit=True, connect_timeout=2)
    except Exception:
        yield None
        return
    name = f"calwatch_test_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    with admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    base, _, _ = PG_ADMIN_URL.rpartition("/")
    try:
        yield f"{base}/{name}"
    finally:
        import psycopg

        with psycopg.connect(_pg_conninfo(PG_ADMIN_URL), autocommit=True) as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: os.PathLike[str]) -> str:
    """A fresh empty database: SQLite file, or a new PostgreSQL schema (see module docstring)."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path}/calwatch.db"
    pg = request.getfixturevalue("pg_database")
    if pg is None:
        pytest.skip(f"PostgreSQL does not answer at {PG_ADMIN_URL}")
    import psycopg

    schema = f"t_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(_pg_conninfo(pg), autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    return f"{pg}?options=-csearch_path%3D{schema}"


@pytest.fixture
def migrated_db(db_url: str) -> Iterator[object]:
    """A Database at schema head on ``db_url``, with a FakeClock."""
    from service.storage import Database, upgrade

    db = Database(db_url, clock=FakeClock())
    upgrade(db.engine)
    try:
        yield db
    finally:
        db.dispose()


@pytest.fixture
def clock() -> FakeClock:
    """A FakeClock starting at 1_765_000_000.0 Unix seconds."""
    return FakeClock()
