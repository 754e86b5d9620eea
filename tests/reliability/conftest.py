"""Reliability tests: real ``calwatch serve`` processes (see rel_helpers.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from private_pg import PrivatePostgres, unavailable_reason


@pytest.fixture
def private_pg() -> Iterator[PrivatePostgres]:
    """A private PostgreSQL server with a fresh database, destroyed afterwards (skips when
    none can be started)."""
    why = unavailable_reason()
    if why:
        pytest.skip(f"no private PostgreSQL server: {why}")
    try:
        pg = PrivatePostgres()
        pg.start()
        pg.create_database()
    except (RuntimeError, OSError) as e:
        pytest.skip(f"could not start a private PostgreSQL server: {e}")
    try:
        yield pg
    finally:
        pg.destroy()
