"""The ``detection`` keys: defaults, per-camera overrides, what the daemon builds, and errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from service.config import load_settings, parse_settings
from service.daemon.tag_detection import detection_settings
from service.errors import InvalidConfig
from service.vision.apriltag import DetectionSettings, DetectorConfig

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"


def with_detection(rig_detection: object = None, camera_detection: object = None) -> dict:
    d = yaml.safe_load(EXAMPLE.read_text())
    rig = d["rigs"][0]
    rig.pop("detection", None)
    if rig_detection is not None:
        rig["detection"] = rig_detection
    if camera_detection is not None:
        rig["cameras"][2]["detection"] = camera_detection  # "side"
    return d


def parse(d: dict):
    return parse_settings(yaml.safe_dump(d), {})


def test_the_defaults_are_the_automatic_settings_the_bench_measures() -> None:
    (rig,) = parse(with_detection()).rigs
    for cam in rig.cameras:
        assert detection_settings(rig, cam.id) == DetectionSettings()
    (example,) = load_settings(EXAMPLE, {}).rigs
    assert detection_settings(example, "side") == DetectionSettings()


def test_a_camera_overrides_only_the_keys_it_gives() -> None:
    (rig,) = parse(with_detection({"decimate": 2, "min_tag_px": 30}, {"min_tag_px": 12})).rigs
    side = detection_settings(rig, "side")
    assert (side.decimate, side.refine_edges, side.min_tag_px) == (2.0, None, 12.0)
    wrist = detection_settings(rig, "wrist")
    assert (wrist.decimate, wrist.refine_edges, wrist.min_tag_px) == (2.0, None, 30.0)
    (rig,) = parse(with_detection(camera_detection={"refine_edges": False})).rigs
    side = detection_settings(rig, "side")
    assert side.attempts(40.0) == (
        DetectorConfig(quad_decimate=2.0, refine_edges=False, refine_passes=2),
        DetectorConfig(quad_decimate=1.0, refine_edges=False, refine_passes=2),
    )
    assert detection_settings(rig, "wrist").attempts(40.0)[0] == DetectorConfig()


def test_the_rigs_tag_family_reaches_the_detector() -> None:
    d = with_detection()
    d["rigs"][0]["fixed_tags"]["family"] = "tag25h9"
    (rig,) = parse(d).rigs
    assert detection_settings(rig, "side").attempts(None)[0].family == "tag25h9"


@pytest.mark.parametrize(
    ("rig_detection", "camera_detection", "key", "why"),
    [
        ({"decimate": "fast"}, None, "detection.decimate", "decimate is auto or a number from 1"),
        ({"decimate": 0.5}, None, "detection.decimate", "decimate is auto or a number from 1"),
        ({"decimate": True}, None, "detection.decimate", "decimate is auto or a number from 1"),
        ({"refine_edges": "maybe"}, None, "detection.refine_edges", "auto, true or false"),
        ({"min_tag_px": 0}, None, "detection.min_tag_px", "greater than 0"),
        ({"min_tag_pixels": 20}, None, "detection.min_tag_pixels", "unknown key"),
        (None, {"decimate": 9}, "cameras[2].detection.decimate", "from 1 to 8"),
    ],
)
def test_bad_detection_keys_name_the_key_and_what_to_give(
    rig_detection: object, camera_detection: object, key: str, why: str
) -> None:
    with pytest.raises(InvalidConfig) as e:
        parse(with_detection(rig_detection, camera_detection))
    msg = str(e.value)
    assert key in msg.replace("cameras[side]", "cameras[2]"), msg
    assert why in msg, msg


def test_config_check_exits_2_with_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(with_detection({"decimate": "fast"})))
    r = subprocess.run(
        [sys.executable, "-m", "service.cli", "config", "check", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "detection.decimate" in lines[0], r.stderr
