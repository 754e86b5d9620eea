"""`calibrate handeye --intrinsics` and `calibrate stereo --left/--right` take an intrinsics-only
camera file of every format (rendered views; the exact intrinsics written in each format)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from calib_sim import SPEC, render_setup
from cli_files import write_board
from typer.testing import CliRunner

from service.calibration.formats import dump_camera, load_camera_file
from service.calibration.model import CameraCalibration
from service.cli import _register, app

_register()
runner = CliRunner()


def _board(tmp: Path) -> Path:
    p = tmp / "board.yaml"
    write_board(p, SPEC)
    return p


def _intrinsics_only(tmp: Path, name: str, cam: CameraCalibration, fmt: str) -> Path:
    """``cam`` as a file without any mounting (calwatch: no parent / T_parent_camera keys)."""
    p = tmp / f"{name}.{fmt}"
    text = dump_camera(dataclasses.replace(cam, camera_id=name), fmt)  # type: ignore[arg-type]
    if fmt == "calwatch":
        doc = yaml.safe_load(text)
        assert "T_parent_camera" not in doc and "parent" not in doc
    p.write_text(text)
    assert not load_camera_file(text).has_extrinsics
    return p


@pytest.fixture(scope="module")
def eye_in_hand(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, object]:
    tmp = tmp_path_factory.mktemp("he")
    v = render_setup("eye-in-hand", 43, n_poses=8)
    entries = []
    for i, (img, T) in enumerate(zip(v.images, v.T_base_ee, strict=True)):
        cv2.imwrite(str(tmp / f"p{i}.png"), img)
        entries.append({"image": f"p{i}.png", "T_base_ee": {"matrix": T.tolist()}})
    (tmp / "poses.yaml").write_text(yaml.safe_dump(entries))
    return tmp, _board(tmp), v


@pytest.mark.parametrize("fmt", ["calwatch", "ros", "opencv", "mrcal"])
def test_handeye_takes_an_intrinsics_only_file(
    eye_in_hand: tuple[Path, Path, object], fmt: str
) -> None:
    tmp, board, v = eye_in_hand
    cam = CameraCalibration(
        camera_id="wrist",
        serial="",
        intrinsics=v.camera,  # type: ignore[attr-defined]
        parent="base",
        T_parent_camera=np.eye(4),
        has_extrinsics=False,
    )
    intr = _intrinsics_only(tmp, "wrist", cam, fmt)
    out = tmp / f"he-{fmt}.yaml"
    args = ["calibrate", "handeye", "--board", str(board), "--intrinsics", str(intr)]
    args += ["--setup", "eye-in-hand", "--poses", str(tmp / "poses.yaml"), "--out", str(out)]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.stderr
    X = np.array(yaml.safe_load(out.read_text())["T_ee_camera"]["matrix"])
    assert np.linalg.norm(X[:3, 3] - v.X_true[:3, 3]) < 1e-3  # type: ignore[attr-defined]


def test_stereo_takes_intrinsics_only_files(tmp_path: Path) -> None:
    from service.geometry import make_T, rvec_to_R
    from service.sim import Scene, SimCamera, render_frame

    v = render_setup("eye-to-hand", 52, n_poses=5, distance_m=(0.35, 0.5), spread=0.3)
    T_lr = make_T(rvec_to_R([0.0, 0.01, 0.0]), [0.06, 0.0, 0.0])
    right = SimCamera(camera_id="right", model=v.camera, parent="cam", T_parent_camera=T_lr)
    scene = Scene(cameras=(v.scene.cameras[0], right), board=v.scene.board, table_z_m=None)
    rows = []
    for i, T in enumerate(v.T_base_ee):
        cv2.imwrite(str(tmp_path / f"l{i}.png"), v.images[i])
        img = render_frame(scene, "right", T, 0.0, np.random.default_rng(i))
        cv2.imwrite(str(tmp_path / f"r{i}.png"), img)
        rows.append({"left": f"l{i}.png", "right": f"r{i}.png"})
    (tmp_path / "pairs.yaml").write_text(yaml.safe_dump(rows))
    cam = CameraCalibration(
        camera_id="x",
        serial="",
        intrinsics=v.camera,
        parent="base",
        T_parent_camera=np.eye(4),
        has_extrinsics=False,
    )
    left = _intrinsics_only(tmp_path, "left", cam, "calwatch")
    right_file = _intrinsics_only(tmp_path, "right", cam, "opencv")
    out = tmp_path / "stereo.yaml"
    res = runner.invoke(
        app,
        [
            "calibrate",
            "stereo",
            "--board",
            str(_board(tmp_path)),
            "--left",
            str(left),
            "--right",
            str(right_file),
            "--pairs",
            str(tmp_path / "pairs.yaml"),
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.stderr
    assert abs(yaml.safe_load(out.read_text())["baseline_m"] - 0.06) < 0.5e-3
