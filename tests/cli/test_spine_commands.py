"""calwatch config check, token new, db upgrade/current/downgrade, demo --no-serve (the story)."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from service.cli import _register, app
from service.config import TokenConfig

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"


@pytest.fixture(scope="module")
def cli() -> CliRunner:
    _register()
    return CliRunner()


def test_config_check_accepts_the_example(cli: CliRunner) -> None:
    r = cli.invoke(app, ["config", "check", str(EXAMPLE)])
    assert r.exit_code == 0, r.output
    assert "ok (1 rig(s)" in r.output and "wrist (wrist, 1280x720 pinhole)" in r.output


def test_config_check_names_the_key_and_exits_2(cli: CliRunner, tmp_path: Path) -> None:
    d = yaml.safe_load(EXAMPLE.read_text())
    d["rigs"][0]["board"]["square_length"] = 34.5
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(d))
    r = cli.invoke(app, ["config", "check", str(bad)])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1
    assert "rigs[arm-1].board.square_length" in lines[0] and "looks like millimetres" in lines[0]


def test_config_check_decodes_webhook_secrets_as_serve_does(cli: CliRunner, tmp_path: Path) -> None:
    d = yaml.safe_load(EXAMPLE.read_text())
    # starts with whsec_ (the schema's check) but decodes to 2 bytes: serve would refuse it
    d["alerts"] = [{"kind": "webhook", "url": "http://127.0.0.1:9/hook", "secret": "whsec_abc"}]
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(d))
    r = cli.invoke(app, ["config", "check", str(bad)])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1
    assert "alerts[0].secret" in lines[0] and "decodes to 2 bytes" in lines[0]


def test_token_new_prints_the_token_and_its_config_line(cli: CliRunner) -> None:
    r = cli.invoke(app, ["token", "new", "--role", "ingest", "--name", "capture-2"])
    assert r.exit_code == 0
    token = re.search(r"token \(shown once[^:]*\): (\S+)", r.output).group(1)
    line = r.output.strip().splitlines()[-1].strip().removeprefix("- ")
    cfg = TokenConfig.model_validate(yaml.safe_load(line))
    assert cfg.role == "ingest" and cfg.name == "capture-2"
    assert cfg.sha256 == hashlib.sha256(token.encode()).hexdigest()
    assert cli.invoke(app, ["token", "new", "--role", "root"]).exit_code == 2


def test_db_upgrade_current_downgrade(cli: CliRunner, db_url: str, tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    d = yaml.safe_load(EXAMPLE.read_text())
    d["database_url"] = db_url
    cfg.write_text(yaml.safe_dump(d))
    r = cli.invoke(app, ["db", "upgrade", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    from service.storage import head_revision

    assert f"empty -> {head_revision()}" in r.output
    r = cli.invoke(app, ["db", "current", "--config", str(cfg)])
    assert "up to date" in r.output
    r = cli.invoke(app, ["db", "downgrade", "--config", str(cfg), "--to", "base"])
    assert r.exit_code == 0 and "-> empty" in r.output


def test_db_upgrade_on_an_unreachable_database_exits_2(cli: CliRunner, tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    d = yaml.safe_load(EXAMPLE.read_text())
    d["database_url"] = "postgresql+psycopg://nobody@127.0.0.1:1/none?connect_timeout=1"
    cfg.write_text(yaml.safe_dump(d))
    r = cli.invoke(app, ["db", "upgrade", "--config", str(cfg)])
    assert r.exit_code == 2
    assert "cannot use the database 127.0.0.1:1/none" in r.output


@pytest.mark.slow
def test_demo_no_serve_tells_the_whole_story(cli: CliRunner, tmp_path: Path) -> None:
    """Issue 8's acceptance: the bump is caught, alerted and recovered (about 100 s here)."""
    r = cli.invoke(app, ["demo", "--no-serve", "--dir", str(tmp_path / "demo")])
    assert r.exit_code == 0, r.output
    out = " ".join(r.output.split())  # rich wraps long lines
    assert "bump caught (episode flagged): yes" in out
    assert "alert: fixed_tag_drift on overhead" in out
    assert "recalibration: run 1 succeeded: version 2 active" in out
    assert "clean episode on the new version: yes" in out and "gate open again: yes" in out
    m = re.search(r"recovered overhead mounting vs truth: ([0-9.]+) mm, ([0-9.]+) deg", out)
    assert m is not None, out
    assert float(m.group(1)) < 0.5 and float(m.group(2)) < 0.05  # the bump: 5 mm, 0.3 deg
    from service.storage import Database

    db = Database(f"sqlite:///{tmp_path / 'demo' / 'calwatch.db'}", clock=lambda: 0.0)
    try:
        with db.read() as uow:
            v = uow.calibrations.active("arm-1")
            assert v is not None and v.source == "recalibration"
            assert {c.camera_id for c in v.cameras} == {"wrist", "overhead", "side"}
            assert [e.status for e in uow.episodes.recent("arm-1")][::-1] == [
                "ok", "ok", "flagged", "ok", "ok",
            ]  # fmt: skip
    finally:
        db.dispose()
