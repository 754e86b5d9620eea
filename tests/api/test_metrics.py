"""/metrics: access, the text format, HELP and units on every metric, storage gauges."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from api_helpers import EXAMPLE, auth
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families
from status_seed import seed

from service.config import load_settings
from service.daemon import Daemon, build
from service.daemon.metrics import DETECTION_SECONDS, count_frame, drift_metric_name

#: Families that count things (no unit applies); every other one must end in a base unit.
COUNTS = {
    "calwatch_ingest_frames",
    "calwatch_ingest_robot_states",
    "calwatch_episodes",
    "calwatch_alerts_firing",
    "calwatch_recalibration_runs",
    "calwatch_calibration_active_version",
    "calwatch_drift_flagged",
    "calwatch_gate_open",
    "calwatch_ingest_queue_depth",
    "calwatch_ingest_queue_capacity",
    "calwatch_storage_up",
}
UNIT_SUFFIXES = ("_seconds", "_meters", "_radians", "_pixels", "_ratio", "_bytes")


def _daemon(tmp_path: Path, clock: Any, *, public: bool) -> Daemon:
    s = load_settings(EXAMPLE, {})
    s = s.model_copy(
        update={
            "database_url": f"sqlite:///{tmp_path}/m.db",
            "spool_dir": str(tmp_path / "spool"),
            "metrics": s.metrics.model_copy(update={"public": public}),
        }
    )
    d = build(s, clock=clock)
    seed(d.db, s, clock)
    return d


@pytest.fixture
def seeded(tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    d = _daemon(tmp_path, clock, public=False)
    try:
        yield d
    finally:
        d.close()


def test_needs_a_read_token_unless_public(seeded: Daemon, tmp_path: Path, clock: Any) -> None:
    with TestClient(seeded.app) as c:
        assert c.get("/metrics").status_code == 401
        assert c.get("/metrics", headers=auth("read")).status_code == 200
    d = _daemon(tmp_path / "public", clock, public=True)
    try:
        with TestClient(d.app) as c:
            assert c.get("/metrics").status_code == 200
    finally:
        d.close()


def test_exposition_parses_with_help_and_units(seeded: Daemon) -> None:
    count_frame("arm-1", "overhead", "queued")
    count_frame("arm-1", "overhead", "sampled_out")
    DETECTION_SECONDS.labels("arm-1", "overhead").observe(0.031)
    with TestClient(seeded.app) as c:
        r = c.get("/metrics", headers=auth("read"))
    assert r.headers["content-type"].startswith("text/plain")
    text = r.text
    families = {f.name: f for f in text_string_to_metric_families(text)}
    assert families, "nothing exposed"
    typed = set(re.findall(r"^# TYPE (\S+) ", text, re.M))
    helped = {m: h for m, h in re.findall(r"^# HELP (\S+) (.*)$", text, re.M)}
    assert typed <= set(helped), f"no HELP line: {sorted(typed - set(helped))}"
    for name, f in families.items():
        assert f.documentation.strip(), f"{name} has an empty HELP"
        assert name.startswith("calwatch_"), name
        if name not in COUNTS:
            assert name.endswith(UNIT_SUFFIXES), f"{name} needs a base-unit suffix"
        assert not re.search(r"_(mm|deg|ms|px)$", name), name
    assert "calwatch_ingest_frames_total" in text  # counters end in _total
    # the drift gauges come from storage, in metres, with their thresholds
    drift = families["calwatch_fixed_tag_drift_meters"].samples
    assert [(s.labels["camera"], s.value) for s in drift] == [("overhead", pytest.approx(0.0037))]
    thr = families["calwatch_threshold_fixed_tag_drift_meters"].samples
    assert thr[0].value == pytest.approx(0.002)
    firing = {
        (s.labels["kind"], s.labels["severity"]): s.value
        for s in families["calwatch_alerts_firing"].samples
    }
    assert sum(firing.values()) == 1 and firing[("fixed_tag_drift", "warning")] == 1
    gate = families["calwatch_gate_open"].samples
    assert [(s.labels["rig"], s.value) for s in gate] == [("arm-1", 0.0)]
    eps = {s.labels["status"]: s.value for s in families["calwatch_episodes"].samples}
    assert eps["flagged"] == 1 and eps["ok"] == 4 and eps["recording"] == 1
    assert families["calwatch_calibration_active_version"].samples[0].value == 2
    hist = families["calwatch_detection_duration_seconds"]
    assert hist.type == "histogram"


def test_units_convert_to_base_units() -> None:
    assert drift_metric_name("fixed_tag_drift_mm", "mm") == (
        "calwatch_fixed_tag_drift_meters",
        1e-3,
    )
    name, f = drift_metric_name("camera_rotation_deg", "deg") or ("", 0.0)
    assert name == "calwatch_camera_rotation_radians" and f == pytest.approx(0.0174533, rel=1e-5)
    assert drift_metric_name("temporal_offset_ms", "ms") == (
        "calwatch_temporal_offset_seconds",
        1e-3,
    )
    assert drift_metric_name("ee_projection_px", "px") == ("calwatch_ee_projection_pixels", 1.0)
    assert drift_metric_name("led_level", "dn") is None
    with pytest.raises(ValueError, match="outcome"):
        count_frame("arm-1", "wrist", "dropped")
