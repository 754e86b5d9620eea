"""The ``calwatch`` command line: one Typer app, each command group in its own module.

Exit codes everywhere: 0 success, 1 a calibration that ran but failed its quality gate,
2 bad input (one clear line saying what to fix).
"""

from __future__ import annotations

import typer

from service.cli._common import Group

app = typer.Typer(
    cls=Group,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="Calwatch: calibration monitoring and recalibration for robot camera rigs.",
)


def _register() -> None:
    """Attach every command module to ``app`` (imported here so ``--help`` stays quick to load)."""
    from service.cli import sim

    app.add_typer(sim.app, name="sim")
    from service.cli import serve

    app.command("serve")(serve.serve)
    from service.cli import db

    app.add_typer(db.app, name="db")
    from service.cli import config_cmd

    app.add_typer(config_cmd.app, name="config")
    from service.cli import token

    app.add_typer(token.app, name="token")
    from service.cli import calibrate

    app.add_typer(calibrate.app, name="calibrate")
    from service.cli import demo

    app.command("demo")(demo.demo)
    from service.cli import export

    app.command("export")(export.export)
    from service.cli import capture, status_cmd

    app.command("capture")(capture.capture)
    app.command("status")(status_cmd.status)
    from service.cli import recalibrate

    app.command("recalibrate")(recalibrate.recalibrate)
    app.command("validate")(recalibrate.validate)
    from service.cli import alerts_cmd

    app.add_typer(alerts_cmd.app, name="alerts")


def main() -> None:
    """Console-script entry point."""
    _register()
    app()
