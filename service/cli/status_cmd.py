"""``calwatch status``: every rig's health, gate, cameras, alerts and running recalibration."""

from __future__ import annotations

import json
import os
from typing import Any

import typer

from service.cli._common import fail

_STYLE = {"ok": "green", "warn": "yellow", "error": "red", "stale": "bright_black"}


def status(
    url: str = typer.Option("http://127.0.0.1:8000", "--url", help="The daemon's base URL."),
    as_json: bool = typer.Option(False, "--json", help="Print /v1/status as JSON."),
) -> None:
    """Show what /v1/status says (token from CALWATCH_TOKEN); exit 1 when a rig may not record."""
    from rich.console import Console

    from service.client import CalwatchClient
    from service.errors import CalwatchError

    token = os.environ.get("CALWATCH_TOKEN")
    if not token:
        fail("set CALWATCH_TOKEN to a token with the read role (calwatch token new --role read)")
    try:
        with CalwatchClient(url, token) as cw:
            body = cw.get_status()
            gates = {r["rig_id"]: cw.get_gate(r["rig_id"]) for r in body.get("rigs", [])}
    except CalwatchError as e:
        fail(e.message)
    if as_json:
        print(json.dumps({**body, "gates": gates}, indent=2))
    else:
        render(body, gates, Console())
    if any(not g.get("ok", False) for g in gates.values()):
        raise SystemExit(1)


def render(body: dict[str, Any], gates: dict[str, dict[str, Any]], console: Any) -> None:
    """A table per rig: cameras with health and latest values; gate, alerts, recalibration."""
    from rich.table import Table

    rigs = body.get("rigs", [])
    if not rigs:
        console.print("no rigs configured")
    for r in rigs:
        health = r.get("health", "ok")
        gate = gates.get(r["rig_id"], {})
        may = "[green]may record[/]" if gate.get("ok") else "[red]DO NOT RECORD[/]"
        console.print(
            f"[bold]rig {r['rig_id']}[/]  [{_STYLE.get(health, 'white')}]{health.upper()}[/]  "
            f"active version {r.get('active_version')}  {may}"
        )
        for reason in gate.get("reasons", []):
            console.print(f"  gate: {reason.get('message')}")
        t = Table(show_edge=False, pad_edge=False)
        for col in ("camera", "role", "health", "latest", "why"):
            t.add_column(col)
        for c in r.get("cameras", []):
            h = c.get("health", "ok")
            latest = ", ".join(
                f"{m['kind']}={m['value']:.3g}"
                for m in c.get("metrics", [])
                if m.get("value") is not None
            )
            t.add_row(
                c["camera_id"],
                c.get("role", ""),
                f"[{_STYLE.get(h, 'white')}]{h}[/]",
                latest or "-",
                "; ".join(c.get("reasons", [])) or "",
            )
        console.print(t)
        for a in r.get("alerts", []):
            console.print(f"  [red]alert {a['id']}[/] {a['severity']} {a['kind']}: {a['summary']}")
        run = r.get("recalibration")
        if run:
            p = run.get("progress", {})
            console.print(
                f"  recalibration {run['run_id']}: {run['state']} "
                f"({p.get('poses_done')}/{p.get('poses_total')} poses)"
            )
