"""Fixtures of the recalibration tests: a migrated SQLite database with the example rig."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from service.storage import Database, upgrade


class ServiceClock:
    """Unix seconds that move only when told."""

    def __init__(self, t: float = 1_765_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def sqlite_db(tmp_path: Path) -> Iterator[Database]:
    db = Database(f"sqlite:///{tmp_path}/calwatch.db", clock=ServiceClock())
    upgrade(db.engine)
    try:
        yield db
    finally:
        db.dispose()
