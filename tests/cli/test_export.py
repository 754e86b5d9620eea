"""calwatch export and export_dir: every version as calwatch/ROS/OpenCV YAML plus its report."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from service.calibration.formats import from_calwatch_yaml, from_opencv_yaml, from_ros_yaml
from service.calibration.report import PLOTS
from service.cli import _register, app
from service.config import load_settings, nominal_cameras, nominal_tag_references
from service.daemon import Daemon, build

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
RIG = "arm-1"
ADMIN = {"Authorization": "Bearer dev-admin-token"}
CAMERAS = ("wrist", "overhead", "side")


@pytest.fixture(scope="module")
def cli() -> CliRunner:
    if not any(c.name == "export" for c in app.registered_commands):
        _register()
    return CliRunner()


def _config(tmp_path: Path, db_url: str, export_dir: Path | None = None) -> Path:
    d = yaml.safe_load(EXAMPLE.read_text())
    d["database_url"] = db_url
    d["spool_dir"] = str(tmp_path / "spool")
    if export_dir is not None:
        d["export_dir"] = str(export_dir)
    p = tmp_path / "calwatch.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def _import(c: TestClient, fx_scale: float, activate: bool) -> int:
    rig = load_settings(EXAMPLE, {}).rigs[0]
    cams = []
    for cal in nominal_cameras(rig):
        j = cal.to_json()
        j["K"][0][0] *= fx_scale
        j["K"][1][1] *= fx_scale
        j["rms_px"] = 0.2
        cams.append(j)
    body = {"cameras": cams, "tag_references": [t.to_json() for t in nominal_tag_references(rig)]}
    r = c.post(
        f"/v1/rigs/{RIG}/calibrations?activate={str(activate).lower()}", json=body, headers=ADMIN
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


@pytest.fixture
def daemon_cfg(db_url: str, tmp_path: Path, clock: Any) -> Iterator[tuple[Daemon, Path]]:
    cfg = _config(tmp_path, db_url)
    d = build(load_settings(cfg, {}), clock=clock)
    try:
        yield d, cfg
    finally:
        d.close()


def _check_version(folder: Path, version: dict[str, Any]) -> None:
    for cam in version["cameras"]:
        cid = cam["camera_id"]
        K = np.array(cam["K"])
        cw = from_calwatch_yaml((folder / f"{cid}.calwatch.yaml").read_text())
        ros = from_ros_yaml((folder / f"{cid}.ros.yaml").read_text(), camera_id=cid)
        cv = from_opencv_yaml((folder / f"{cid}.opencv.yaml").read_text(), camera_id=cid)
        for cal in (cw, ros, cv):
            assert np.allclose(cal.intrinsics.K, K, rtol=1e-9)
            assert np.allclose(cal.intrinsics.dist, cam["dist"], atol=1e-12)
            assert (cal.intrinsics.width, cal.intrinsics.height) == (cam["width"], cam["height"])
        assert np.allclose(cw.T_parent_camera, cam["T_parent_camera"]["matrix"], atol=1e-12)
    report = json.loads((folder / "report.json").read_text())
    assert report["version_id"] == version["id"]
    html = (folder / "report.html").read_text()
    for plot in PLOTS:
        assert f'data-plot="{plot}"' in html


def test_export_writes_every_version_and_points_active(
    cli: CliRunner, daemon_cfg: tuple[Daemon, Path], tmp_path: Path
) -> None:
    d, cfg = daemon_cfg
    out = tmp_path / "export"
    with TestClient(d.app) as c:
        v1 = _import(c, 1.0, activate=True)
        v2 = _import(c, 1.01, activate=False)
        r = cli.invoke(app, ["export", "--rig", RIG, "--out", str(out), "--config", str(cfg)])
        assert r.exit_code == 0, r.output
        assert (
            "exported 2 versions" in r.output
            and "2 new" in r.output
            and f"active v{v1}" in r.output
        )
        rig_dir = out / RIG
        assert sorted(p.name for p in rig_dir.iterdir()) == sorted(
            ["index.json", "active", f"v{v1}", f"v{v2}"]
        )
        for v in (v1, v2):
            names = sorted(p.name for p in (rig_dir / f"v{v}").iterdir())
            expected = [
                f"{cam}.{fmt}.yaml" for cam in CAMERAS for fmt in ("calwatch", "ros", "opencv")
            ]
            expected += [f"{cam}.cameramodel" for cam in CAMERAS] + ["camchain.kalibr.yaml"]
            assert names == sorted([*expected, "report.html", "report.json", "version.json"])
            version = json.loads((rig_dir / f"v{v}" / "version.json").read_text())
            _check_version(rig_dir / f"v{v}", version)
        assert os.readlink(rig_dir / "active") == f"v{v1}"
        index = json.loads((rig_dir / "index.json").read_text())
        assert [(x["id"], x["status"]) for x in index["versions"]] == [
            (v1, "active"),
            (v2, "candidate"),
        ]

        # activate v2: the next export only moves the link and rewrites the statuses
        before = (rig_dir / f"v{v1}" / "report.html").stat().st_mtime_ns
        assert (
            c.post(f"/v1/rigs/{RIG}/calibrations/{v2}/activate", headers=ADMIN).status_code == 200
        )
        r = cli.invoke(app, ["export", "--rig", RIG, "--out", str(out), "--config", str(cfg)])
        assert r.exit_code == 0 and "0 new" in r.output and f"active v{v2}" in r.output
        assert os.readlink(rig_dir / "active") == f"v{v2}"
        assert (
            json.loads((rig_dir / f"v{v1}" / "version.json").read_text())["status"] == "superseded"
        )
        assert (rig_dir / f"v{v1}" / "report.html").stat().st_mtime_ns == before
        assert not [p for p in rig_dir.rglob("*") if p.name.endswith(".tmp")]


def test_export_bad_input_exits_2(cli: CliRunner, tmp_path: Path, clock: Any) -> None:
    cfg = _config(tmp_path, f"sqlite:///{tmp_path}/bad.db")
    build(load_settings(cfg, {}), clock=clock).close()
    r = cli.invoke(
        app, ["export", "--rig", "nope", "--out", str(tmp_path / "o"), "--config", str(cfg)]
    )
    assert r.exit_code == 2 and "no rig 'nope'" in r.output
    assert len([ln for ln in r.output.splitlines() if ln.strip()]) == 1
    afile = tmp_path / "afile"
    afile.write_text("x")
    r = cli.invoke(app, ["export", "--rig", RIG, "--out", str(afile), "--config", str(cfg)])
    assert r.exit_code == 2 and "not a folder" in r.output
    r = cli.invoke(
        app,
        [
            "export",
            "--rig",
            RIG,
            "--out",
            str(tmp_path / "o"),
            "--config",
            str(tmp_path / "missing.yaml"),
        ],
    )
    assert r.exit_code == 2


def test_export_dir_follows_every_activation(tmp_path: Path, clock: Any) -> None:
    out = tmp_path / "exported"
    cfg = _config(tmp_path, f"sqlite:///{tmp_path}/x.db", export_dir=out)
    d = build(load_settings(cfg, {}), clock=clock)
    try:
        watcher = d.app.state.exporter
        # no lifespan: the watcher's thread is not started, the test drives sync() itself
        c = TestClient(d.app)
        watcher.sync()
        assert json.loads((out / RIG / "index.json").read_text())["versions"] == []
        assert not (out / RIG / "active").is_symlink()
        v1 = _import(c, 1.0, activate=True)
        assert [e.active for e in watcher.sync()] == [v1]
        assert os.readlink(out / RIG / "active") == f"v{v1}"
        assert watcher.sync() == []  # nothing changed, nothing written
        v2 = _import(c, 1.02, activate=True)
        assert [e.written for e in watcher.sync()] == [1]
        assert os.readlink(out / RIG / "active") == f"v{v2}"
        c.post(f"/v1/rigs/{RIG}/calibrations/{v1}/activate", headers=ADMIN)  # a rollback
        watcher.sync()
        assert os.readlink(out / RIG / "active") == f"v{v1}"
    finally:
        d.close()
