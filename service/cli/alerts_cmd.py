"""``calwatch alerts sinks`` and ``calwatch alerts enable NAME``: alert sinks on the daemon.

Both talk to the running daemon (``--url``, token from ``CALWATCH_TOKEN``): ``sinks`` (role
read) lists every configured sink, enabled or disabled, with the events it holds and its last
error; ``enable`` (role admin) re-enables a sink a 410 Gone disabled, and its held events then
go out in order. Exit 0 on success, 1 from ``sinks`` when a sink is disabled, 2 on bad input
(an unknown sink, no token, no daemon).
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

import typer

from service.cli._common import Group, fail

app = typer.Typer(
    cls=Group,
    no_args_is_help=True,
    add_completion=False,
    help="Alert sinks: list their state, re-enable one a 410 disabled.",
)

URL = typer.Option("http://127.0.0.1:8000", "--url", help="The daemon's base URL.")


def _client(url: str, role: str) -> Any:
    from service.client import CalwatchClient

    token = os.environ.get("CALWATCH_TOKEN")
    if not token:
        fail(
            f"set CALWATCH_TOKEN to a token with the {role} role (calwatch token new --role {role})"
        )
    return CalwatchClient(url, token)


def _ago(t: float | None) -> str:
    if t is None:
        return "-"
    return f"{max(0.0, time.time() - t):.0f} s ago"


def describe(s: dict[str, Any]) -> str:
    """One line per sink."""
    line = f"{s['name']} ({s['kind']}): {s['state']}, {s['held_events']} held"
    if s.get("disabled_at") is not None:
        line += f", disabled {_ago(s['disabled_at'])}"
    err = s.get("last_error")
    if err:
        status = f"HTTP {err['status']} " if err.get("status") else ""
        line += f"; last error {_ago(err.get('at'))}: {status}{str(err['message'])[:120]}"
    return line


@app.command("sinks")
def sinks(
    url: str = URL,
    as_json: bool = typer.Option(False, "--json", help="Print the sinks as JSON."),
) -> None:
    """List the alert sinks: state, held events, last error.

    Token from CALWATCH_TOKEN (role read). Exit 1 when a sink is disabled.
    """
    from service.errors import CalwatchError

    try:
        with _client(url, "read") as cw:
            listed = cw.alert_sinks()
    except CalwatchError as e:
        fail(e.message)
    if as_json:
        print(json.dumps({"sinks": listed}, indent=2))
    else:
        if not listed:
            print("no alert sinks configured")
        for s in listed:
            print(describe(s))
    if any(s.get("state") == "disabled" for s in listed):
        raise SystemExit(1)


@app.command("enable")
def enable(
    name: str = typer.Argument(..., help="The sink's name (calwatch alerts sinks lists them)."),
    url: str = URL,
) -> None:
    """Re-enable an alert sink a 410 disabled; its held events go out in order.

    Token from CALWATCH_TOKEN (role admin).
    """
    from service.errors import CalwatchError

    try:
        with _client(url, "admin") as cw:
            s = cw.enable_alert_sink(name)
    except CalwatchError as e:
        fail(e.message)
    what = "re-enabled" if s.get("was_disabled") else "was enabled already"
    print(f"{s['name']} {what}; {s['held_events']} held events to deliver")
