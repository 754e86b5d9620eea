"""``calwatch config``: checking a configuration file."""

from __future__ import annotations

from pathlib import Path

import typer

from service.cli._daemon import settings_or_exit

app = typer.Typer(no_args_is_help=True, help="Configuration files.")


@app.command("check")
def check(
    file: Path = typer.Argument(..., help="The configuration file (YAML)."),
) -> None:
    """Validate a configuration; exit 2 with the key, the value and why if it is wrong."""
    s = settings_or_exit(file)
    db = s.database_url.split("@")[-1]
    print(f"{file}: ok ({len(s.rigs)} rig(s), database {db}, {len(s.auth.tokens)} token(s))")
    for r in s.rigs:
        cams = ", ".join(f"{c.id} ({c.role}, {c.width}x{c.height} {c.model})" for c in r.cameras)
        tags = len(r.fixed_tags.ids) if r.fixed_tags else 0
        print(f"  {r.id}: {cams}; {tags} fixed tag(s); robot {r.robot.adapter}")
