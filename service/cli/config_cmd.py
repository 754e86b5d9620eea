"""``calwatch config``: checking a configuration file."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from service.cli._common import Group, fail
from service.cli._daemon import settings_or_exit
from service.errors import InvalidConfig

if TYPE_CHECKING:
    from service.config import Settings

app = typer.Typer(cls=Group, no_args_is_help=True, help="Configuration files.")


@app.command("check")
def check(
    file: Path = typer.Argument(..., help="The configuration file (YAML)."),
) -> None:
    """Validate a configuration; exit 2 with the key, the value and why if it is wrong."""
    s = settings_or_exit(file)
    _check_alert_sinks(s, file)
    db = s.database_url.split("@")[-1]
    print(f"{file}: ok ({len(s.rigs)} rig(s), database {db}, {len(s.auth.tokens)} token(s))")
    for r in s.rigs:
        cams = ", ".join(f"{c.id} ({c.role}, {c.width}x{c.height} {c.model})" for c in r.cameras)
        tags = len(r.fixed_tags.ids) if r.fixed_tags else 0
        print(f"  {r.id}: {cams}; {tags} fixed tag(s); robot {r.robot.adapter}")


def _check_alert_sinks(settings: Settings, file: Path) -> None:
    """Build the alert sinks as ``serve`` does (a webhook secret decoded, names unique), so a
    mistake there fails here too; nothing is sent."""
    from service.alerts.events import Links
    from service.alerts.sinks import make_client, sinks_from_config

    with make_client() as client:
        try:
            sinks_from_config(
                [a.model_dump() for a in settings.alerts],
                links=Links(base_url=settings.public_url),
                client=client,
                clock=time.time,
            )
        except InvalidConfig as e:
            fail(f"{file}: {e.message}")
