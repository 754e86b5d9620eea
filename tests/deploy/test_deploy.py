"""deploy/: the systemd unit verifies, the compose file and what it references, the site configs
load, and the Prometheus rules and Grafana dashboard name only metrics /metrics exposes."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml
from prometheus_client.parser import text_string_to_metric_families

from service.config import load_settings
from service.daemon.metrics import (
    INSTRUMENTS,
    StorageCollector,
    drift_metric_name,
    exposition_registry,
    render,
)
from service.storage import Database, upgrade

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
UNIT = DEPLOY / "calwatch.service"
METRIC_KINDS = {
    "fixed_tag_drift_mm": "mm",
    "camera_shift_mm": "mm",
    "camera_rotation_deg": "deg",
    "wrist_discrepancy_mm": "mm",
    "wrist_discrepancy_window_mm": "mm",
    "temporal_offset_ms": "ms",
    "ee_projection_px": "px",
}


def test_systemd_unit_verifies(tmp_path: Path) -> None:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("systemd-analyze is not installed here")
    unit = tmp_path / "calwatch.service"
    text = UNIT.read_text()
    assert "ExecStart=/opt/calwatch/.venv/bin/calwatch serve" in text
    unit.write_text(text.replace("/opt/calwatch/.venv/bin/calwatch", "/bin/true"))
    r = subprocess.run([exe, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    # verify exits 0 on unknown keys too: any line about our file is a failure
    ours = [ln for ln in (r.stdout + r.stderr).splitlines() if "calwatch.service" in ln]
    assert r.returncode == 0 and not ours, r.stdout + r.stderr
    for hardening in ("NoNewPrivileges=true", "ProtectSystem=strict", "CapabilityBoundingSet="):
        assert hardening in text


def test_compose_config() -> None:
    docker = shutil.which("docker")
    if docker is None:
        pytest.skip("no docker client here")
    probe = subprocess.run([docker, "compose", "version"], capture_output=True, timeout=30)
    if probe.returncode != 0:
        pytest.skip("this docker client has no compose plugin (docker compose version fails)")
    r = subprocess.run(
        [docker, "compose", "-f", str(DEPLOY / "compose.yaml"), "config", "--quiet"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr


def test_compose_references_exist_and_dockerfile_is_hardened() -> None:
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    for name, svc in compose["services"].items():
        for vol in svc.get("volumes", []):
            src = vol.split(":")[0]
            if src.startswith("."):
                assert (DEPLOY / src).exists(), f"{name} mounts missing {src}"
    assert {"postgres", "calwatch-site-a", "calwatch-site-b", "prometheus"} <= set(
        compose["services"]
    )
    docker = (DEPLOY / "Dockerfile").read_text()
    assert re.search(r"^USER 10001", docker, re.M), "the image must not run as root"
    assert "HEALTHCHECK" in docker and "/healthz" in docker


def test_site_configs_load() -> None:
    env = {"CALWATCH_DATABASE_URL": "postgresql+psycopg://calwatch:pw@postgres:5432/calwatch"}
    rigs = set()
    for site in ("site-a.yaml", "site-b.yaml"):
        s = load_settings(DEPLOY / site, env)
        assert s.database_url.startswith("postgresql+psycopg://")
        assert s.metrics.public
        rigs |= {r.id for r in s.rigs}
    assert rigs == {"arm-1", "arm-2"}, "rig ids are unique across the fleet"


def _exposed_names(tmp_path: Path) -> set[str]:
    """Every family name /metrics can expose (drift gauges for every metric kind)."""
    db = Database(f"sqlite:///{tmp_path}/n.db", clock=lambda: 0.0)
    upgrade(db.engine)
    reg = exposition_registry(StorageCollector(db, lambda: [], queue_depth=lambda: (0, 1)))
    names = {f.name for f in text_string_to_metric_families(render(reg).decode())}
    names |= {m.name for m in INSTRUMENTS.collect()}
    for kind, unit in METRIC_KINDS.items():
        named = drift_metric_name(kind, unit)
        assert named is not None
        names |= {named[0], named[0].replace("calwatch_", "calwatch_threshold_", 1)}
    names |= {"calwatch_gate_open"}
    db.dispose()
    return names


def _metric_names(expr: str) -> set[str]:
    return {n for n in re.findall(r"\b(calwatch_[a-z_]+)", expr)}


def _series_base(name: str) -> str:
    return re.sub(r"_(total|bucket|sum|count)$", "", name)


def test_rules_and_dashboard_use_exposed_metrics(tmp_path: Path) -> None:
    names = _exposed_names(tmp_path)
    rules = yaml.safe_load((DEPLOY / "prometheus-rules.yml").read_text())
    exprs: list[str] = [r["expr"] for g in rules["groups"] for r in g["rules"]]
    assert len(exprs) >= 8
    for rule in (r for g in rules["groups"] for r in g["rules"]):
        assert rule["annotations"]["summary"] and rule["labels"]["severity"]
    dash: dict[str, Any] = json.loads((DEPLOY / "grafana" / "calwatch-dashboard.json").read_text())
    exprs += [t["expr"] for p in dash["panels"] for t in p["targets"]]
    used = set().union(*(_metric_names(e) for e in exprs))
    unknown = {n for n in used if _series_base(n) not in names}
    assert not unknown, f"rules/dashboard name metrics /metrics does not expose: {unknown}"
    assert "calwatch_fixed_tag_drift_meters" in used and "calwatch_gate_open" in used
