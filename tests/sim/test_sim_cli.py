"""``calwatch sim render``: images plus a truth.json in API.md's shape, reproducible by seed."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from typer.testing import CliRunner

from service.cli import _register, app
from service.sim import scenario

_register()


def _render(out: Path, *args: str) -> tuple[int, str]:
    r = CliRunner().invoke(app, ["sim", "render", "--out", str(out), *args])
    return r.exit_code, r.output


def test_render_writes_frames_and_truth(tmp_path: Path) -> None:
    code, output = _render(
        tmp_path / "a", "--scenario", "head-stereo", "--frames", "2", "--seed", "4"
    )
    assert code == 0, output
    truth = json.loads((tmp_path / "a" / "truth.json").read_text())
    assert set(truth) >= {"cameras", "board", "tags", "frames"}
    right = truth["cameras"]["right"]
    assert right["parent"] == "left" and right["model"] == "pinhole"
    assert set(right) >= {"width", "height", "model", "K", "dist", "parent", "T_parent_camera"}
    assert np.asarray(right["T_parent_camera"]["matrix"]).shape == (4, 4)
    board = truth["board"]
    assert {k: board[k] for k in ("squares_x", "squares_y", "dictionary", "parent")} == {
        "squares_x": 8,
        "squares_y": 6,
        "dictionary": "DICT_6X6_250",
        "parent": "ee",
    }
    assert board["square_length"] == 0.0345 and board["legacy_pattern"] is False
    assert len(truth["frames"]) == 4
    sc = scenario("head-stereo", seed=4)
    for f in truth["frames"]:
        img = cv2.imread(str(tmp_path / "a" / f["file"]), cv2.IMREAD_UNCHANGED)
        assert img.shape == (720, 1280) and img.dtype == np.uint8
        np.testing.assert_allclose(
            f["T_base_ee"]["matrix"], sc.trajectory.pose(f["t_robot_s"]), atol=1e-12
        )
    code, _ = _render(tmp_path / "b", "--scenario", "head-stereo", "--frames", "2", "--seed", "4")
    assert code == 0
    for f in truth["frames"]:
        assert (tmp_path / "a" / f["file"]).read_bytes() == (
            tmp_path / "b" / f["file"]
        ).read_bytes()


def test_tabletop_truth_lists_the_fixed_tags(tmp_path: Path) -> None:
    code, output = _render(tmp_path, "--scenario", "tabletop", "--frames", "1")
    assert code == 0, output
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert [t["id"] for t in truth["tags"]] == [0, 1, 2, 3]
    assert all(t["size"] == 0.06 for t in truth["tags"])
    assert truth["board"]["parent"] == "base"
    assert {f["camera_id"] for f in truth["frames"]} == {"wrist", "overhead", "side"}


def test_bad_input_exits_2_with_one_line(tmp_path: Path) -> None:
    code, output = _render(tmp_path, "--scenario", "kitchen")
    assert code == 2 and "unknown scenario 'kitchen'" in output and "tabletop" in output
    code, output = _render(tmp_path, "--scenario", "tabletop", "--frames", "0")
    assert code == 2 and "--frames" in output
