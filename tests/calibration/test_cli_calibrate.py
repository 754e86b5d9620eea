"""``calwatch calibrate``: exit codes 0/1/2, files written, one clear line on bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from calib_sim import SPEC, render_setup
from cli_files import write_board, write_camera
from typer.testing import CliRunner

from service.calibration.formats import from_ros_yaml, load_camera_file
from service.cli import _register, app
from service.vision.targets import CharucoSpec

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
TUTORIAL = REAL / "opencv_charuco_tutorial"
_register()
runner = CliRunner()


def _board(tmp: Path, **kw: object) -> Path:
    d = {
        "squares_x": 5,
        "squares_y": 7,
        "square_length": 0.04,
        "marker_length": 0.02,
        "dictionary": "DICT_6X6_250",
        **kw,
    }
    p = tmp / "board.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def _one_line_error(res: object) -> str:
    err = res.stderr.strip()  # type: ignore[attr-defined]
    assert "Traceback" not in err and "Error" not in err.split(":")[0]
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_intrinsics_writes_ros_and_report(tmp_path: Path) -> None:
    out, rep = tmp_path / "cam.yaml", tmp_path / "cam.html"
    imgs = [str(TUTORIAL / f"img_0{i}.jpg") for i in range(4)] + [
        str(TUTORIAL / "singlemarkersoriginal.jpg")
    ]
    res = runner.invoke(
        app,
        [
            "calibrate",
            "intrinsics",
            "--board",
            str(_board(tmp_path)),
            "--camera-id",
            "tutorial",
            "--out",
            str(out),
            "--format",
            "ros",
            "--report",
            str(rep),
            *imgs,
        ],
    )
    assert res.exit_code == 0, res.stderr
    cal = from_ros_yaml(out.read_text())
    assert cal.camera_id == "tutorial" and abs(cal.intrinsics.fx - 457.3) < 1.0
    assert "dropped singlemarkersoriginal.jpg" in res.stderr and "rms 0.188 px (good" in res.stdout
    assert rep.read_text().count("data-plot=") == 4


def test_intrinsics_bad_input_exits_2(tmp_path: Path) -> None:
    board = _board(tmp_path)
    base = [
        "calibrate",
        "intrinsics",
        "--board",
        str(board),
        "--camera-id",
        "c",
        "--out",
        str(tmp_path / "o.yaml"),
    ]
    res = runner.invoke(app, [*base, str(TUTORIAL / "README.md")])
    assert res.exit_code == 2 and "not an image" in _one_line_error(res)
    wrong = _board(tmp_path, squares_x=8, squares_y=6, dictionary="DICT_4X4_50")
    res = runner.invoke(
        app,
        [
            "calibrate",
            "intrinsics",
            "--board",
            str(wrong),
            "--camera-id",
            "c",
            "--out",
            str(tmp_path / "o.yaml"),
            *[str(TUTORIAL / f"img_0{i}.jpg") for i in range(4)],
        ],
    )
    assert res.exit_code == 2 and "board spec" in _one_line_error(res)
    mm = _board(tmp_path, square_length=40.0, marker_length=20.0)
    res = runner.invoke(
        app, [*base[:2], "--board", str(mm), *base[4:], str(TUTORIAL / "img_00.jpg")]
    )
    assert res.exit_code == 2 and "millimetres" in _one_line_error(res)
    assert not (tmp_path / "o.yaml").exists()


def _handeye_files(tmp: Path, seed: int, n: int, **kw: object) -> tuple[Path, Path, Path, object]:
    v = render_setup("eye-in-hand", seed, n_poses=n, **kw)  # type: ignore[arg-type]
    entries = []
    for i, (img, T) in enumerate(zip(v.images, v.T_base_ee, strict=True)):
        cv2.imwrite(str(tmp / f"p{i}.png"), img)
        entries.append({"image": f"p{i}.png", "T_base_ee": {"matrix": T.tolist()}})
    poses = tmp / "poses.yaml"
    poses.write_text(yaml.safe_dump(entries))
    cam = tmp / "cam.yaml"
    write_camera(cam, "wrist", v.camera, "ee")
    board = tmp / "board.yaml"
    write_board(board, SPEC)
    return board, cam, poses, v


def test_handeye_cli(tmp_path: Path) -> None:
    board, cam, poses, v = _handeye_files(tmp_path, 41, 12)
    out = tmp_path / "he.yaml"
    res = runner.invoke(
        app,
        [
            "calibrate",
            "handeye",
            "--board",
            str(board),
            "--intrinsics",
            str(cam),
            "--setup",
            "eye-in-hand",
            "--poses",
            str(poses),
            "--out",
            str(out),
            "--holdout",
            "2",
        ],
    )
    assert res.exit_code == 0, res.stderr
    doc = yaml.safe_load(out.read_text())
    X = np.array(doc["T_ee_camera"]["matrix"])
    assert np.linalg.norm(X[:3, 3] - v.X_true[:3, 3]) < 1e-3  # type: ignore[attr-defined]
    assert len(doc["holdout"]) == 2 and all(h["rms_px"] < 1.0 for h in doc["holdout"])
    assert load_camera_file(cam.read_text()).camera_id == "wrist"


def test_handeye_cli_fk_accuracy(tmp_path: Path) -> None:
    """--fk-accuracy-mm/--fk-accuracy-deg reach the solve: a worse robot gives a larger 1-sigma."""
    board, cam, poses, _ = _handeye_files(tmp_path, 43, 10)
    sigmas = []
    for fk_mm, fk_deg in ((0.1, 0.01), (2.0, 0.2)):
        out = tmp_path / f"he-{fk_mm}.yaml"
        args = ["calibrate", "handeye", "--board", str(board), "--intrinsics", str(cam)]
        args += ["--setup", "eye-in-hand", "--poses", str(poses), "--out", str(out)]
        args += ["--fk-accuracy-mm", str(fk_mm), "--fk-accuracy-deg", str(fk_deg)]
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.stderr
        doc = yaml.safe_load(out.read_text())
        comp = doc["uncertainty_components"]
        assert comp["fk_accuracy"]["translation_mm"] == pytest.approx(fk_mm)
        sigmas.append(np.linalg.norm(doc["uncertainty"]["T_ee_camera"]["translation_mm"]))
    assert sigmas[1] > 2 * sigmas[0]
    res = runner.invoke(app, [*args[:-4], "--fk-accuracy-mm", "-1", "--fk-accuracy-deg", "0.1"])
    assert res.exit_code == 2


def test_handeye_cli_degenerate(tmp_path: Path) -> None:
    board, cam, poses, _ = _handeye_files(tmp_path, 42, 5, max_tilt_deg=0.0)
    out = tmp_path / "he.yaml"
    args = [
        "calibrate",
        "handeye",
        "--board",
        str(board),
        "--intrinsics",
        str(cam),
        "--setup",
        "eye-in-hand",
        "--out",
        str(out),
    ]
    res = runner.invoke(app, [*args, "--poses", str(poses)])
    assert res.exit_code == 2 and "parallel" in _one_line_error(res)
    two = tmp_path / "two.yaml"
    two.write_text(yaml.safe_dump(yaml.safe_load(poses.read_text())[:2]))
    res = runner.invoke(app, [*args, "--poses", str(two)])
    assert res.exit_code == 2 and "at least 3" in _one_line_error(res)
    res = runner.invoke(
        app, [*args[:-2], "--setup", "sideways", "--out", str(out), "--poses", str(two)]
    )
    assert res.exit_code == 2
    assert not out.exists()


@pytest.mark.parametrize("square", [0.0345])
def test_stereo_cli(tmp_path: Path, square: float) -> None:
    from service.geometry import make_T, rvec_to_R
    from service.sim import Scene, SimCamera, render_frame

    v = render_setup("eye-to-hand", 51, n_poses=5, distance_m=(0.35, 0.5), spread=0.3)
    T_lr = make_T(rvec_to_R([0.0, 0.01, 0.0]), [0.06, 0.0, 0.0])
    right = SimCamera(camera_id="right", model=v.camera, parent="cam", T_parent_camera=T_lr)
    scene = Scene(cameras=(v.scene.cameras[0], right), board=v.scene.board, table_z_m=None)
    rows = []
    for i, T in enumerate(v.T_base_ee):
        cv2.imwrite(str(tmp_path / f"l{i}.png"), v.images[i])
        cv2.imwrite(
            str(tmp_path / f"r{i}.png"),
            render_frame(scene, "right", T, 0.0, np.random.default_rng(i)),
        )
        rows.append({"left": f"l{i}.png", "right": f"r{i}.png"})
    (tmp_path / "pairs.yaml").write_text(yaml.safe_dump(rows))
    for name in ("left", "right"):
        write_camera(tmp_path / f"{name}.yaml", name, v.camera, "base")
    write_board(
        tmp_path / "board.yaml",
        CharucoSpec(
            squares_x=8,
            squares_y=6,
            square_length_m=square,
            marker_length_m=0.026,
            dictionary="DICT_6X6_250",
        ),
    )
    out = tmp_path / "stereo.yaml"
    res = runner.invoke(
        app,
        [
            "calibrate",
            "stereo",
            "--board",
            str(tmp_path / "board.yaml"),
            "--left",
            str(tmp_path / "left.yaml"),
            "--right",
            str(tmp_path / "right.yaml"),
            "--pairs",
            str(tmp_path / "pairs.yaml"),
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.stderr
    doc = yaml.safe_load(out.read_text())
    assert abs(doc["baseline_m"] - 0.06) < 0.5e-3 and doc["square_length_check"]["passed"]
