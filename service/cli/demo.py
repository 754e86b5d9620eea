"""``calwatch demo``: the daemon on an embedded database with the example rig.

For now the story is: a fresh SQLite database under ``--dir``, the example rig synced, and a
sample calibration (the example's nominal intrinsics and mountings) imported and activated.
"""

from __future__ import annotations

from pathlib import Path

import typer

from service.cli._common import fail

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
DEV_TOKENS = {"read": "dev-read-token", "ingest": "dev-ingest-token", "admin": "dev-admin-token"}


def demo(
    port: int = typer.Option(8000, "--port", min=0, max=65535, help="TCP port of the daemon."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind."),
    no_serve: bool = typer.Option(False, "--no-serve", help="Print a summary and exit."),
    workdir: Path = typer.Option(Path("var/demo"), "--dir", help="Where the demo keeps its data."),
    config: Path = typer.Option(EXAMPLE, "--config", help="The rig configuration to demo."),
) -> None:
    """Start Calwatch on a simulated rig with the embedded database and a sample calibration."""
    from service.cli._daemon import settings_or_exit, setup_logging
    from service.config import nominal_cameras, nominal_tag_references
    from service.daemon import build, serve

    settings = settings_or_exit(config)
    setup_logging()
    if not settings.rigs:
        fail(f"{config} describes no rig to demo")
    workdir.mkdir(parents=True, exist_ok=True)
    db_path = workdir / "calwatch.db"
    for p in (db_path, workdir / "calwatch.db-wal", workdir / "calwatch.db-shm"):
        p.unlink(missing_ok=True)
    settings = settings.model_copy(
        update={
            "database_url": f"sqlite:///{db_path.resolve()}",
            "spool_dir": str((workdir / "spool").resolve()),
        }
    )
    daemon = build(settings)
    lines = [f"calwatch demo: database {db_path}"]
    with daemon.db.write() as uow:
        for rig in settings.rigs:
            v = uow.calibrations.create(
                rig.id,
                cameras=nominal_cameras(rig),
                tag_references=nominal_tag_references(rig),
                source="import",
                note="demo: nominal calibration from the configuration",
            )
            v = uow.calibrations.activate(rig.id, v.id)
            cams = ", ".join(f"{c.camera_id} ({c.parent})" for c in v.cameras)
            lines.append(f"  rig {rig.id}: calibration version {v.id} active; cameras {cams}")
    url = f"http://{host}:{port}"
    lines += [
        f"  API: {url}/v1/status  (docs: {url}/docs)",
        f"  tokens: read {DEV_TOKENS['read']}, ingest {DEV_TOKENS['ingest']}, "
        f"admin {DEV_TOKENS['admin']}",
        f"  try: curl -H 'Authorization: Bearer {DEV_TOKENS['read']}' {url}/v1/status",
    ]
    print("\n".join(lines))
    if no_serve:
        daemon.close()
        return
    serve(daemon, host=host, port=port)
