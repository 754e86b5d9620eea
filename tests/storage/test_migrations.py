"""Migrations upgrade from empty and downgrade to empty, on SQLite and PostgreSQL."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest
from sqlalchemy import inspect, text

from service.storage import Database, at_head, current_revision, downgrade, head_revision, upgrade
from service.storage.tables import Base


def test_upgrade_from_empty_and_downgrade_to_empty(db_url: str) -> None:
    db = Database(db_url, clock=lambda: 0.0)
    try:
        assert current_revision(db.engine) is None
        upgrade(db.engine)
        assert current_revision(db.engine) == head_revision()
        assert at_head(db.engine)
        tables = set(inspect(db.engine).get_table_names())
        assert set(Base.metadata.tables) <= tables
        upgrade(db.engine)  # a second upgrade is a no-op
        downgrade(db.engine, "base")
        assert current_revision(db.engine) is None
        assert set(inspect(db.engine).get_table_names()) <= {"alembic_version"}
        upgrade(db.engine)
        assert at_head(db.engine)
    finally:
        db.dispose()


@pytest.mark.filterwarnings("ignore:.*expression-based index")
def test_migrated_schema_matches_the_models(db_url: str) -> None:
    """Autogenerate finds nothing to add: the migration and tables.py describe one schema."""
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    db = Database(db_url, clock=lambda: 0.0)
    try:
        upgrade(db.engine)
        with db.engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == []
    finally:
        db.dispose()


def test_sqlite_connection_settings(tmp_path) -> None:
    db = Database(f"sqlite:///{tmp_path}/p.db", clock=lambda: 0.0)
    try:
        with db.engine.connect() as conn:
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
            assert conn.execute(text("PRAGMA busy_timeout")).scalar() == 30000
            assert conn.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL
    finally:
        db.dispose()


def test_sqlite_writes_begin_immediate(tmp_path) -> None:
    """A write unit of work holds the write lock from its first statement (no deferred trap)."""
    path = tmp_path / "w.db"
    db = Database(f"sqlite:///{path}", clock=lambda: 0.0)
    upgrade(db.engine)
    other = sqlite3.connect(path, timeout=0, isolation_level=None)
    try:
        with db.write() as uow:
            uow.session.execute(text("SELECT 1"))
            try:
                other.execute("BEGIN IMMEDIATE")
                got_lock = True
                other.execute("ROLLBACK")
            except sqlite3.OperationalError:
                got_lock = False
        assert not got_lock
        with db.read() as uow:
            uow.session.execute(text("SELECT 1"))
            other.execute("BEGIN IMMEDIATE")  # a reader leaves the write lock free
            other.execute("ROLLBACK")
    finally:
        other.close()
        db.dispose()


def test_every_revision_steps_up_and_down(tmp_path) -> None:
    """Each migration on its own, both ways (SQLite; batch mode is where steps go wrong)."""
    from alembic.script import ScriptDirectory

    from service.storage.migrate import alembic_config

    revs = [s.revision for s in ScriptDirectory.from_config(alembic_config()).walk_revisions()]
    revs.reverse()  # base first
    db = Database(f"sqlite:///{tmp_path}/steps.db", clock=lambda: 0.0)
    try:
        for rev in revs:
            upgrade(db.engine, rev)
            assert current_revision(db.engine) == rev
        for prev in [*reversed(revs[:-1]), None]:
            downgrade(db.engine, prev or "base")
            assert current_revision(db.engine) == prev
    finally:
        db.dispose()


def test_robot_states_stored_before_0005_are_kept_a_full_retention_span(db_url: str) -> None:
    """0005 stamps existing robot states as received at the upgrade, so the first retention
    sweep after it keeps them (it goes by when states were received, not by robot time)."""
    from datetime import UTC, datetime, timedelta

    db = Database(db_url, clock=lambda: datetime.now(UTC).timestamp())
    try:
        upgrade(db.engine, "0004")
        rigs, states = Base.metadata.tables["rigs"], Base.metadata.tables["robot_states"]
        t = datetime.now(UTC)
        with db.engine.begin() as conn:  # only the columns 0004 has
            conn.execute(
                rigs.insert().values(
                    id="r", robot_adapter="none", in_config=True, created_at=t, updated_at=t
                )
            )
            conn.execute(
                states.insert().values(rig_id="r", timestamp=12.5, T_base_ee=np.eye(4).tolist())
            )
        upgrade(db.engine)
        now = datetime.now(UTC)
        with db.write() as uow:
            assert uow.robot_states.delete_received_before(now - timedelta(days=1)) == 0
            assert uow.robot_states.delete_received_before(now + timedelta(minutes=1)) == 1
    finally:
        db.dispose()
