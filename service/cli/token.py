"""``calwatch token``: new API tokens."""

from __future__ import annotations

import hashlib
import secrets

import typer

from service.cli._common import Group

app = typer.Typer(cls=Group, no_args_is_help=True, help="API tokens.")


@app.command("new")
def new(
    role: str = typer.Option(..., "--role", help="read, ingest or admin."),
    name: str | None = typer.Option(None, "--name", help="Name in the config (default: the role)."),
) -> None:
    """Print a new token once, and the config line that holds its SHA-256."""
    from service.cli._common import fail

    if role not in ("read", "ingest", "admin"):
        fail(f"--role must be read, ingest or admin, not {role!r}")
    token = "cw_" + secrets.token_urlsafe(32)
    digest = hashlib.sha256(token.encode()).hexdigest()
    print(f"token (shown once; give it to the client): {token}")
    print("add under auth.tokens in the config:")
    print(f'  - {{name: {name or role}, role: {role}, sha256: "{digest}"}}')
