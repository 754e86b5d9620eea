"""``calwatch export``: every calibration version of a rig as files (calwatch, ROS, OpenCV)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from service.cli._common import fail
from service.cli._daemon import describe_db_error, settings_or_exit


def export(
    rig: str = typer.Option(..., "--rig", help="The rig id."),
    out: Path = typer.Option(..., "--out", help="Folder to write into (DIR/<rig>/v<id>/...)."),
    config: Path = typer.Option(
        ..., "--config", envvar="CALWATCH_CONFIG", help="The configuration file (its database)."
    ),
) -> None:
    """Write every version of RIG as DIR/<rig>/v<id>/<camera>.{calwatch,ros,opencv}.yaml,
    report.json, report.html and version.json, plus DIR/<rig>/index.json and the
    DIR/<rig>/active symlink. Versions already exported are not rewritten."""
    from service.api.export import export_rig
    from service.errors import CalwatchError
    from service.storage import Database, at_head

    settings = settings_or_exit(config)
    if out.exists() and not out.is_dir():
        fail(f"--out {out} exists and is not a folder; give a folder")
    try:
        db = Database(settings.database_url, clock=time.time)
        current = at_head(db.engine)
    except Exception as e:
        fail(describe_db_error(settings.database_url, e))
    if not current:
        db.dispose()
        fail(
            f"the database is not at the current schema; run calwatch db upgrade --config {config}"
        )
    try:
        result = export_rig(db, rig, out, progress=lambda s: print(f"  wrote {s}", flush=True))
    except CalwatchError as e:
        fail(e.message)
    except OSError as e:
        fail(f"cannot write into {out}: {e.strerror or e}")
    finally:
        db.dispose()
    active = f"active v{result.active}" if result.active is not None else "no active version"
    print(
        f"exported {result.versions} versions of {rig} to {result.folder} "
        f"({result.written} new, {active})"
    )
