"""Alembic environment: the connection comes from Calwatch (service.storage.migrate).

Run by hand, it takes the URL from ``-x url=...`` or ``CALWATCH_DATABASE_URL``.
"""

from __future__ import annotations

import os

from alembic import context

from service.storage.db import make_engine
from service.storage.tables import Base

config = context.config
target_metadata = Base.metadata


def _configure_and_run(connection: object) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=True,
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure_and_run(connection)
        return
    url = context.get_x_argument(as_dictionary=True).get("url") or os.environ.get(
        "CALWATCH_DATABASE_URL"
    )
    if not url:
        raise SystemExit("give the database: alembic -x url=sqlite:///./calwatch.db upgrade head")
    engine = make_engine(url)
    with engine.execution_options(calwatch_write=True).begin() as conn:
        _configure_and_run(conn)
    engine.dispose()


def run_offline() -> None:
    url = context.get_x_argument(as_dictionary=True).get("url") or os.environ.get(
        "CALWATCH_DATABASE_URL", "sqlite://"
    )
    context.configure(
        url=url, target_metadata=target_metadata, render_as_batch=True, literal_binds=True
    )
    with context.begin_transaction():
        context.run_migrations()


if context.is_offline_mode():
    run_offline()
else:
    run_online()
