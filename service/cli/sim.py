"""``calwatch sim``: the synthetic rig's tools."""

from __future__ import annotations

import typer

app = typer.Typer(no_args_is_help=True, help="Simulated rig: rendered frames, robot, capture.")


@app.command("robot-bridge")
def robot_bridge(
    port: int = typer.Option(..., "--port", help="TCP port (0: any free port, printed)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind."),
    fail_on_move: int | None = typer.Option(
        None, "--fail-on-move", min=1, help="Answer the Nth /move with 500 (a robot fault)."
    ),
    hang_on_move: int | None = typer.Option(
        None, "--hang-on-move", min=1, help="Let the Nth /move hang until /stop arrives."
    ),
    time_scale: float = typer.Option(
        1.0, "--time-scale", min=0.001, help="Run simulated motion this many times faster."
    ),
) -> None:
    """Serve API.md's robot bridge (GET /state, POST /move, POST /stop) over a simulated robot."""
    from service.cli._common import fail
    from service.sim.robot_bridge import bind, make_bridge_robot, serve

    if not 0 <= port < 65536:
        fail(f"--port must be between 0 (any free port) and 65535, got {port}")
    try:
        sock = bind(host, port)
    except OSError as e:
        fail(f"cannot listen on {host}:{port} ({e.strerror or e}); choose another --port or --host")
    bound_port = sock.getsockname()[1]
    robot = make_bridge_robot(
        fail_on_move=fail_on_move, hang_on_move=hang_on_move, time_scale=time_scale
    )
    typer.echo(f"calwatch robot bridge on http://{host}:{bound_port} (Ctrl-C to stop)", err=True)
    serve(robot, sock)
