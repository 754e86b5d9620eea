"""calwatch capture pushes a video file's frames to a live daemon; calwatch status reads it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from live import live_server
from sqlalchemy import select
from typer.testing import CliRunner

from service.cli import _register, app
from service.config import load_settings, nominal_cameras, nominal_tag_references
from service.daemon import Daemon, build
from service.daemon.metrics import INSTRUMENTS
from service.sim.render import render_frame
from service.sim.scenarios import tabletop
from service.storage.tables import Frame

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
FPS = 10.0
N_FRAMES = 8
START_S = 1_765_000_100.0
OFFSET_S = 0.25


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An mp4 of the wrist camera's rendered view at 10 frames/s (the arm moving)."""
    sc = tabletop(seed=3, duration_s=2.0)
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("video") / "wrist.mp4"
    frames = [
        render_frame(sc.scene, "wrist", sc.trajectory.pose(k / FPS), k / FPS, rng)
        for k in range(N_FRAMES)
    ]
    h, w = frames[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), FPS, (w, h))
    assert out.isOpened(), "OpenCV cannot write mp4v here"
    for f in frames:
        out.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) if f.ndim == 2 else f)
    out.release()
    return path


@pytest.fixture
def daemon(tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    s = load_settings(EXAMPLE, {})
    s = s.model_copy(
        update={"database_url": f"sqlite:///{tmp_path}/c.db", "spool_dir": str(tmp_path / "sp")}
    )
    d = build(s, clock=clock)
    rig = s.rigs[0]
    with d.db.write() as uow:
        v = uow.calibrations.create(
            rig.id,
            cameras=nominal_cameras(rig),
            tag_references=nominal_tag_references(rig),
            source="import",
        )
        uow.calibrations.activate(rig.id, v.id)
    try:
        yield d
    finally:
        d.close()


def _cli(args: list[str], token: str | None) -> Any:
    _register()
    env = {"CALWATCH_TOKEN": token} if token else {"CALWATCH_TOKEN": ""}
    return CliRunner().invoke(app, args, env=env)


def _count(outcome: str) -> float:
    labels = {"rig": "arm-1", "camera": "wrist", "outcome": outcome}
    return INSTRUMENTS.get_sample_value("calwatch_ingest_frames_total", labels) or 0.0


def _detections() -> float:
    labels = {"rig": "arm-1", "camera": "wrist"}
    return INSTRUMENTS.get_sample_value("calwatch_detection_duration_seconds_count", labels) or 0.0


def test_capture_pushes_a_files_frames_in_robot_time(video: Path, daemon: Daemon) -> None:
    before = {o: _count(o) for o in ("queued", "sampled_out")}
    detected = _detections()
    with live_server(daemon.app) as url:
        r = _cli(
            [
                "capture",
                "--url", url, "--rig", "arm-1", "--camera", "wrist",
                "--source", str(video), "--start", str(START_S),
                "--clock-offset", str(OFFSET_S),
            ],
            "dev-ingest-token",
        )  # fmt: skip
        assert r.exit_code == 0, r.output
        assert f"read {N_FRAMES} frames, sent {N_FRAMES}" in r.output
        assert daemon.pipeline is not None and daemon.pipeline.drain(timeout_s=60)
        with daemon.db.session(write=False) as s:
            stamps = sorted(s.scalars(select(Frame.timestamp).where(Frame.camera_id == "wrist")))
    # sample_hz 5 keeps every other 10 fps frame; each is start + position + offset
    assert len(stamps) == N_FRAMES // 2
    expected = START_S + OFFSET_S + np.arange(0, N_FRAMES, 2) / FPS
    assert np.allclose(stamps, expected, atol=1e-3)
    # and /metrics counted them by outcome
    assert _count("queued") - before["queued"] == N_FRAMES // 2
    assert _count("sampled_out") - before["sampled_out"] == N_FRAMES // 2
    # every queued frame's detection was timed
    assert _detections() - detected == N_FRAMES // 2


def test_capture_bad_input_is_one_line(video: Path, daemon: Daemon, tmp_path: Path) -> None:
    r = _cli(["capture", "--rig", "arm-1", "--camera", "wrist", "--source", "x.mp4"], "t")
    assert r.exit_code == 2 and "no such file" in r.output
    r = _cli(["capture", "--rig", "arm-1", "--camera", "wrist", "--source", str(video)], None)
    assert r.exit_code == 2 and "CALWATCH_TOKEN" in r.output
    with live_server(daemon.app) as url:
        args = ["capture", "--url", url, "--rig", "arm-1", "--source", str(video)]
        r = _cli([*args, "--camera", "nope"], "dev-ingest-token")
        assert r.exit_code == 2 and "has no camera 'nope'" in r.output
        r = _cli([*args, "--camera", "wrist"], "dev-read-token")
        assert r.exit_code == 2 and "ingest" in r.output


def test_status_command(daemon: Daemon) -> None:
    with live_server(daemon.app) as url:
        r = _cli(["status", "--url", url], "dev-read-token")
        assert r.exit_code == 0, r.output
        assert "rig arm-1" in r.output and "may record" in r.output
        for cam in ("wrist", "overhead", "side"):
            assert cam in r.output
        r = _cli(["status", "--url", url], "wrong-token")
        assert r.exit_code == 2 and "not one this service knows" in r.output
