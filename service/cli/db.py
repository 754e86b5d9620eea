"""``calwatch db``: schema migrations."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from service.cli._common import Group, fail
from service.cli._daemon import describe_db_error, settings_or_exit

app = typer.Typer(
    cls=Group, no_args_is_help=True, help="Database schema: upgrade, downgrade, current."
)

ConfigOpt = typer.Option(..., "--config", help="The configuration file (its database_url).")


@app.command("upgrade")
def upgrade(config: Path = ConfigOpt) -> None:
    """Apply every pending migration (the daemon also does this at start)."""
    from service.storage import Database, current_revision, head_revision
    from service.storage import upgrade as run

    settings = settings_or_exit(config)
    try:
        db = Database(settings.database_url, clock=time.time)
        before = current_revision(db.engine)
        run(db.engine)
        after = current_revision(db.engine)
        db.dispose()
    except Exception as e:
        fail(describe_db_error(settings.database_url, e))
    print(f"database schema: {before or 'empty'} -> {after} (head {head_revision()})")


@app.command("downgrade")
def downgrade(
    config: Path = ConfigOpt,
    to: str = typer.Option(..., "--to", help="Target revision; 'base' empties the database."),
) -> None:
    """Undo migrations down to a revision (``--to base`` drops every Calwatch table)."""
    from service.storage import Database, current_revision
    from service.storage import downgrade as run

    settings = settings_or_exit(config)
    try:
        db = Database(settings.database_url, clock=time.time)
        before = current_revision(db.engine)
        run(db.engine, to)
        after = current_revision(db.engine)
        db.dispose()
    except Exception as e:
        fail(describe_db_error(settings.database_url, e))
    print(f"database schema: {before or 'empty'} -> {after or 'empty'}")


@app.command("current")
def current(config: Path = ConfigOpt) -> None:
    """Print the schema revision of the database and the head revision."""
    from service.storage import Database, current_revision, head_revision

    settings = settings_or_exit(config)
    try:
        db = Database(settings.database_url, clock=time.time)
        rev = current_revision(db.engine)
        db.dispose()
    except Exception as e:
        fail(describe_db_error(settings.database_url, e))
    head = head_revision()
    print(f"database schema: {rev or 'empty'} (head {head}{', up to date' if rev == head else ''})")
