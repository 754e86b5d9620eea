"""``calwatch serve``: the daemon."""

from __future__ import annotations

from pathlib import Path

import typer

from service.cli._common import fail
from service.cli._daemon import describe_db_error, settings_or_exit, setup_logging
from service.errors import InvalidConfig


def serve(
    config: Path = typer.Option(..., "--config", help="The configuration file (YAML)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind."),
    port: int = typer.Option(8000, "--port", min=0, max=65535, help="TCP port."),
    access_log: bool = typer.Option(
        False, "--access-log", help="Log every request (frames arrive at hundreds a second)."
    ),
) -> None:
    """Run the daemon: apply pending migrations, sync the rigs, serve the API."""
    from service.daemon import build
    from service.daemon import serve as run

    settings = settings_or_exit(config)
    setup_logging()
    try:
        daemon = build(settings)
    except InvalidConfig as e:  # found while building (e.g. an alert sink's secret)
        fail(f"{config}: {e.message}")
    except Exception as e:  # a database that does not answer or cannot be migrated
        fail(describe_db_error(settings.database_url, e))
    run(daemon, host=host, port=port, access_log=access_log)
