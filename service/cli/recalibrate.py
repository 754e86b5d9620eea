"""``calwatch recalibrate`` and ``calwatch validate``: start a run on the daemon and follow it.

Both talk to the running daemon (``--url``, token from ``CALWATCH_TOKEN``, admin role): the
daemon drives the robot and receives the capture workers' frames. ``--config`` names the
configuration the daemon runs with, so a rig id that is not in it is refused before anything
moves. With ``--watch`` (recalibrate) a progress bar follows the run to its end; ``validate``
always waits and prints the report. Exit 0: succeeded; 1: the run failed (validation, robot,
a silent camera: the reason is printed); 2: bad input.

``calwatch recalibrate --arm FOR_S`` (and ``--disarm``) arms the rig for automatic runs instead
of starting one (``recalibration.require_armed``: a drift or scheduled run moves the robot only
while armed and no episode records) and prints until when.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from service.cli._common import fail

FINAL = ("succeeded", "failed", "interrupted")
POLL_S = 0.5


def _client(url: str) -> Any:
    from service.client import CalwatchClient

    token = os.environ.get("CALWATCH_TOKEN")
    if not token:
        fail("set CALWATCH_TOKEN to a token with the admin role (calwatch token new --role admin)")
    return CalwatchClient(url, token, timeout_s=30.0)


def _check_rig(config: Path | None, rig: str) -> None:
    if config is None:
        return
    from service.cli._daemon import settings_or_exit

    settings = settings_or_exit(config)
    if settings.rig(rig) is None:
        known = ", ".join(r.id for r in settings.rigs) or "none"
        fail(f"{config}: no rig {rig!r} (configured: {known})")


def follow(
    get: Callable[[], dict[str, Any]],
    *,
    console: Any,
    sleep: Callable[[float], None] = time.sleep,
    bar: bool = True,
) -> dict[str, Any]:
    """Poll a run until it ends, with a rich progress bar of its poses; the final run."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    run = get()
    if not bar:
        while run["state"] not in FINAL:
            sleep(POLL_S)
            run = get()
        return run
    with Progress(
        TextColumn("[bold]{task.fields[state]:<10}"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f} poses"),
        TextColumn("{task.fields[eta]}"),
        TimeElapsedColumn(),
        console=console,
    ) as progress:
        p = run["progress"]
        task = progress.add_task("run", total=max(1, p["poses_total"]), state=run["state"], eta="")
        while True:
            p = run["progress"]
            eta = "" if p.get("eta_s") is None else f"~{p['eta_s']:.0f} s left"
            progress.update(
                task,
                completed=p["poses_done"],
                total=max(1, p["poses_total"]),
                state=run["state"],
                eta=eta,
            )
            if run["state"] in FINAL:
                break
            sleep(POLL_S)
            run = get()
    return run


def report(run: dict[str, Any], console: Any) -> None:
    """The outcome: the version, each check, or the reason of the failure."""
    state = run["state"]
    colour = {"succeeded": "green", "failed": "red", "interrupted": "yellow"}.get(state, "white")
    line = f"run {run['run_id']} [{colour}]{state}[/]"
    if run.get("result_version") is not None:
        line += f", version {run['result_version']}"
    console.print(line)
    for c in (run.get("validation") or {}).get("checks", []):
        mark = "[green]ok[/]  " if c["passed"] else "[red]FAIL[/]"
        cam = c["camera_id"] or "rig"
        console.print(
            f"  {mark} {c['name']:<26} {cam:<18} {c['value']:.3g} {c['unit']} "
            f"(limit {c['threshold']:g})"
        )
    if run.get("error"):
        console.print(f"  reason: {run['error']['message']}")


def _run(
    kind: str, url: str, config: Path | None, rig: str, reason: str, watch: bool, as_json: bool
) -> None:
    import json

    from rich.console import Console

    from service.errors import CalwatchError

    _check_rig(config, rig)
    console = Console(stderr=True)
    try:
        with _client(url) as cw:
            if kind == "recalibration":
                start, get = cw.start_recalibration, cw.get_recalibration
            else:
                start, get = cw.start_validation, cw.get_validation
            run_id = start(rig, reason)
            console.print(f"{kind} run {run_id} of {rig} started")
            if not watch:
                print(json.dumps(get(rig, run_id)) if as_json else run_id)
                return
            run = follow(
                lambda: get(rig, run_id),
                console=console,
                bar=not as_json,
            )
    except CalwatchError as e:
        fail(e.message)
    if as_json:
        print(json.dumps(run, indent=2))
    else:
        report(run, Console())
    if run["state"] != "succeeded":
        raise SystemExit(1)


def _arm(url: str, config: Path | None, rig: str, for_s: float, as_json: bool) -> None:
    import json
    import math

    from service.errors import CalwatchError

    if not math.isfinite(for_s) or for_s < 0:
        fail(f"--arm takes seconds >= 0 (0 disarms), got {for_s:g}")
    _check_rig(config, rig)
    try:
        with _client(url) as cw:
            state = cw.arm(rig, for_s) if for_s > 0 else cw.disarm(rig)
    except CalwatchError as e:
        fail(e.message)
    if as_json:
        print(json.dumps(state, indent=2))
        return
    if state["armed"]:
        line = f"{rig} armed for automatic runs until {state['armed_until']}"
        if state.get("held") == "episode_recording":
            line += f" (waiting while episodes record: {', '.join(state['recording_episodes'])})"
    else:
        line = f"{rig} disarmed: automatic runs wait as waiting_for_arm"
    if not state.get("require_armed", True):
        line += " (this rig's config does not require an arm)"
    print(line)


def recalibrate(
    config: Path = typer.Option(..., "--config", help="The daemon's configuration file."),
    rig: str = typer.Option(..., "--rig", help="The rig to recalibrate."),
    watch: bool = typer.Option(False, "--watch", help="Follow the run with a progress bar."),
    reason: str = typer.Option("manual (calwatch recalibrate)", "--reason", help="Why."),
    url: str = typer.Option("http://127.0.0.1:8000", "--url", help="The daemon's base URL."),
    as_json: bool = typer.Option(False, "--json", help="Print the run as JSON."),
    arm: float | None = typer.Option(
        None,
        "--arm",
        metavar="FOR_S",
        help="Arm RIG for automatic (drift, schedule) runs for FOR_S seconds instead of "
        "starting a run; 0 disarms.",
    ),
    disarm: bool = typer.Option(False, "--disarm", help="Disarm RIG (automatic runs wait)."),
) -> None:
    """Start an automated recalibration of RIG on the daemon (token: CALWATCH_TOKEN, admin)."""
    if arm is not None and disarm:
        fail("give --arm FOR_S or --disarm, not both")
    if arm is not None or disarm:
        _arm(url, config, rig, 0.0 if disarm else arm or 0.0, as_json)
        return
    _run("recalibration", url, config, rig, reason, watch, as_json)


def validate(
    rig: str = typer.Option(..., "--rig", help="The rig whose active calibration to validate."),
    config: Path | None = typer.Option(None, "--config", help="The daemon's configuration."),
    reason: str = typer.Option("manual (calwatch validate)", "--reason", help="Why."),
    url: str = typer.Option("http://127.0.0.1:8000", "--url", help="The daemon's base URL."),
    as_json: bool = typer.Option(False, "--json", help="Print the run as JSON."),
) -> None:
    """Validate RIG's active calibration on the live rig and print the report (exit 1: fails)."""
    _run("validation", url, config, rig, reason, True, as_json)
