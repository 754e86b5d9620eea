"""``calwatch sim``: the synthetic rig's tools."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from service.cli._common import Group

app = typer.Typer(
    cls=Group, no_args_is_help=True, help="Simulated rig: rendered frames, robot, capture."
)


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
    max_reach: float | None = typer.Option(
        None,
        "--max-reach",
        min=0.01,
        help="Refuse (422) poses farther than this from the base (m).",
    ),
) -> None:
    """Serve API.md's robot bridge (GET /state, POST /move, POST /stop) over a simulated robot."""
    from service.cli._common import fail
    from service.robots import ReachLimits
    from service.sim.robot_bridge import bind, make_bridge_robot, serve

    if not 0 <= port < 65536:
        fail(f"--port must be between 0 (any free port) and 65535, got {port}")
    try:
        sock = bind(host, port)
    except OSError as e:
        fail(f"cannot listen on {host}:{port} ({e.strerror or e}); choose another --port or --host")
    bound_port = sock.getsockname()[1]
    robot = make_bridge_robot(
        fail_on_move=fail_on_move,
        hang_on_move=hang_on_move,
        time_scale=time_scale,
        reach=None if max_reach is None else ReachLimits(max_reach_m=max_reach),
    )
    typer.echo(f"calwatch robot bridge on http://{host}:{bound_port} (Ctrl-C to stop)", err=True)
    serve(robot, sock)


def _pose(T: Any) -> dict[str, Any]:
    import numpy as np

    return {"matrix": [[float(x) for x in row] for row in np.asarray(T)]}


@app.command()
def render(
    scenario: str = typer.Option(..., "--scenario", help="tabletop or head-stereo"),
    out: Path = typer.Option(..., "--out", help="directory for the images and truth.json"),
    frames: int = typer.Option(10, "--frames", help="time steps; each gives one image per camera"),
    seed: int = typer.Option(0, "--seed", help="seed of textures, motion and noise"),
) -> None:
    """Render a scenario: <out>/<camera>/<step>.png for every camera and step, and truth.json."""
    import cv2
    import numpy as np

    from service.cli._common import fail, write_atomic
    from service.sim import render_frame, truth_document
    from service.sim import scenario as make_scenario
    from service.sim.scenarios import FRAME_RATE_HZ

    if frames < 1:
        fail("--frames must be at least 1")
    if seed < 0:
        fail("--seed must be >= 0")
    try:
        sc = make_scenario(scenario, seed=seed, duration_s=frames / FRAME_RATE_HZ + 1.0)
    except ValueError as exc:
        fail(str(exc))
    if out.exists() and not out.is_dir():
        fail(f"--out {out} exists and is not a directory")
    rng = np.random.default_rng(seed)
    scene, traj = sc.scene, sc.trajectory
    records: list[dict[str, Any]] = []
    exposure = scene.imaging.exposure_s
    with typer.progressbar(range(frames), label="rendering", file=None) as steps:
        for i in steps:
            t = i / sc.frame_rate_hz
            T_be = traj.pose(t)
            T_end = traj.pose(t + exposure) if exposure > 0 else None
            for cam in scene.cameras:
                img = render_frame(scene, cam.camera_id, T_be, t, rng, T_base_ee_end=T_end)
                ok, png = cv2.imencode(".png", img)
                if not ok:
                    fail(f"could not encode frame {i} of camera {cam.camera_id}")
                rel = f"{cam.camera_id}/{i:06d}.png"
                write_atomic(out / rel, png.tobytes())
                rec: dict[str, Any] = {
                    "file": rel,
                    "camera_id": cam.camera_id,
                    "timestamp": scene.camera_timestamp(cam.camera_id, t),
                    "T_base_ee": _pose(T_be),
                    "t_robot_s": t,
                    "T_base_camera": _pose(scene.T_base_camera(cam.camera_id, T_be, t)),
                }
                if scene.board is not None:
                    rec["T_base_board"] = _pose(scene.T_base_board(T_be))
                records.append(rec)
    write_atomic(out / "truth.json", json.dumps(truth_document(sc, records), indent=1))
    typer.echo(f"wrote {len(records)} images and truth.json to {out}")
