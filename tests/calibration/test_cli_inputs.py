"""``calwatch calibrate`` inputs: videos, ROS 1/2 bags, MCAP, directories, globs, inverted
prints, the corner fraction, POSES forms and CSV, stereo streams paired by time, warnings.

Every input is made here from the simulator's rendered views and checked against the truth.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from calib_sim import SPEC, Views, render_setup
from cli_files import write_board, write_camera
from typer.testing import CliRunner

from service.calibration.formats import load_camera_file
from service.cli import _register, app
from service.cli.calibrate import collect_warnings
from service.geometry import make_T, quat_xyzw_from_T, rvec_to_R
from service.sim import Scene, SimCamera, render_frame
from service.vision.charuco import detect_charuco
from service.vision.targets import CharucoSpec

rosbags = pytest.importorskip("rosbags", reason="rosbags (a dependency) is not installed")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

_register()
runner = CliRunner()
PERIOD_S = 0.1  # the rendered streams' frame period


@pytest.fixture(scope="module")
def views() -> Views:
    return render_setup("eye-in-hand", 61, n_poses=10)


@pytest.fixture(scope="module")
def files(views: Views, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("inputs")
    board = d / "board.yaml"
    write_board(board, SPEC)
    cam = d / "cam.yaml"
    write_camera(cam, "wrist", views.camera, "ee")
    imgs = d / "imgs"
    imgs.mkdir()
    for i, im in enumerate(views.images):
        cv2.imwrite(str(imgs / f"v{i:02d}.png"), im)
    return {"dir": d, "board": board, "cam": cam, "imgs": imgs}


def _intrinsics(files: dict[str, Path], *inputs: str, extra: tuple[str, ...] = ()) -> Any:
    out = files["dir"] / "out.yaml"
    out.unlink(missing_ok=True)
    res = runner.invoke(
        app,
        [
            "calibrate",
            "intrinsics",
            "--board",
            str(files["board"]),
            "--camera-id",
            "wrist",
            "--out",
            str(out),
            *extra,
            *inputs,
        ],
    )
    return res, out


def _check_camera(out: Path, views: Views, n_views: int, res: Any) -> None:
    assert res.exit_code == 0, res.stderr
    cal = load_camera_file(out.read_text())
    true = views.camera
    # 10 views of the 640x360 render: fx -0.07 %, cx +0.23 px, cy +0.09 px from the PNGs
    # (-0.16 %, -0.36 px, -0.16 px through the lossy mp4v codec)
    assert abs(cal.intrinsics.fx / true.fx - 1) < 0.005, (cal.intrinsics.fx, true.fx)
    assert abs(cal.intrinsics.cx - true.cx) < 1.0 and abs(cal.intrinsics.cy - true.cy) < 1.0
    assert f" {n_views} views" in res.stdout


@pytest.fixture(scope="module")
def reference_K(files: dict[str, Path]) -> np.ndarray:
    """K calibrated from the PNG directory: a lossless source must give exactly this."""
    res, out = _intrinsics(files, str(files["imgs"]))
    assert res.exit_code == 0, res.stderr
    return load_camera_file(out.read_text()).intrinsics.K


def _same_K(out: Path, K: np.ndarray) -> None:
    assert np.allclose(load_camera_file(out.read_text()).intrinsics.K, K, rtol=0, atol=1e-9)


def _one_line_error(res: Any) -> str:
    lines = [x for x in res.stderr.strip().splitlines() if x.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    return str(lines[0])


# --- images, directories, globs -----------------------------------------------------------------


def test_directory_and_glob_give_the_same_views(views: Views, files: dict[str, Path]) -> None:
    res, out = _intrinsics(files, str(files["imgs"]))
    _check_camera(out, views, 10, res)
    res2, out2 = _intrinsics(files, str(files["imgs"] / "v0[0-5].png"))
    _check_camera(out2, views, 6, res2)
    res2, out2 = _intrinsics(files, str(files["imgs"]), extra=("--every", "2"))
    _check_camera(out2, views, 5, res2)
    assert "v08.png" in res2.stdout and "v09.png" not in res2.stdout
    res2, _ = _intrinsics(files, str(files["imgs"]), extra=("--fps", "2"))
    assert "--fps is for videos and bags" in _one_line_error(res2)
    res3, _ = _intrinsics(files, str(files["dir"] / "nothing*.png"))
    assert "no file matches" in _one_line_error(res3)
    res4, _ = _intrinsics(files, str(files["dir"] / "missing.png"))
    assert "does not exist" in _one_line_error(res4)


# --- video ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(("fourcc", "ext"), [("FFV1", "avi"), ("mp4v", "mp4")])
def test_video_file(
    views: Views, files: dict[str, Path], fourcc: str, ext: str, reference_K: np.ndarray
) -> None:
    path = files["dir"] / f"capture.{ext}"
    h, w = views.images[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 1 / PERIOD_S, (w, h), False)
    assert vw.isOpened(), f"this OpenCV cannot write {fourcc}"
    for im in views.images:
        vw.write(im)
    vw.release()
    res, out = _intrinsics(files, str(path))
    _check_camera(out, views, 10, res)
    if fourcc == "FFV1":  # lossless
        _same_K(out, reference_K)
    assert "capture." + ext + "#9" in res.stdout  # frames are named by their index
    res, out = _intrinsics(files, str(path), extra=("--every", "2"))
    _check_camera(out, views, 5, res)
    assert f"capture.{ext}#8" in res.stdout and f"capture.{ext}#9" not in res.stdout
    res, out = _intrinsics(files, str(path), extra=("--fps", str(0.5 / PERIOD_S)))
    _check_camera(out, views, 5, res)
    res, _ = _intrinsics(files, str(path), extra=("--fps", "2", "--every", "2"))
    assert "not both" in _one_line_error(res)


# --- bags and MCAP -------------------------------------------------------------------------------


def _image_msg(store: Any, img: np.ndarray, t: float, encoding: str) -> Any:
    T = store.types
    sec = int(t)
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))
    ros1 = "seq" in T["std_msgs/msg/Header"].__dataclass_fields__
    header = T["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id="cam")
    if encoding == "png":
        ok, buf = cv2.imencode(".png", img)
        assert ok
        return T["sensor_msgs/msg/CompressedImage"](
            header=header, format="png", data=np.frombuffer(buf.tobytes(), np.uint8)
        )
    if encoding == "rgb8":
        data = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif encoding == "mono16":
        data = img.astype(np.uint16) * 257
    else:
        data = img
    h, w = img.shape[:2]
    raw = np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    return T["sensor_msgs/msg/Image"](
        header=header,
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=raw.size // h,
        data=raw,
    )


def write_bag(
    path: Path, streams: dict[str, list[tuple[float, np.ndarray]]], kind: str, encoding: str
) -> None:
    """Write ``{topic: [(time s, gray image), ...]}`` as a ROS 1 bag, a ROS 2 sqlite3 bag or
    a ROS 2 mcap bag with rosbags' writers."""
    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    msgtype = "sensor_msgs/msg/CompressedImage" if encoding == "png" else "sensor_msgs/msg/Image"
    writer: Any = (
        Writer1(path)
        if ros1
        else Writer2(
            path,
            version=9,
            storage_plugin=StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3,
        )
    )
    with writer:
        conns = {tp: writer.add_connection(tp, msgtype, typestore=store) for tp in streams}
        msgs = sorted((t, tp, im) for tp, rows in streams.items() for t, im in rows)
        for t, tp, im in msgs:
            msg = _image_msg(store, im, t, encoding)
            data = store.serialize_ros1(msg, msgtype) if ros1 else store.serialize_cdr(msg, msgtype)
            writer.write(conns[tp], round((t + 1000.0) * 1e9), data)


@pytest.mark.parametrize(
    ("kind", "encoding"), [("ros1", "mono8"), ("ros2", "png"), ("mcap", "rgb8"), ("ros1", "mono16")]
)
def test_bags(
    views: Views, files: dict[str, Path], kind: str, encoding: str, reference_K: np.ndarray
) -> None:
    bag = files["dir"] / f"cap_{kind}_{encoding}{'.bag' if kind == 'ros1' else ''}"
    rows = [(100.0 + PERIOD_S * i, im) for i, im in enumerate(views.images)]
    noise = np.full_like(views.images[0], 128)
    write_bag(bag, {"/cam/image": rows, "/other/image": [(100.0, noise)]}, kind, encoding)
    res, out = _intrinsics(files, str(bag), extra=("--topic", "/cam/image"))
    _check_camera(out, views, 10, res)
    _same_K(out, reference_K)
    assert "/cam/image@100.900000" in res.stdout  # named by the header stamp
    if kind == "mcap":  # the bare .mcap file inside the bag directory reads the same
        (mcap,) = bag.glob("*.mcap")
        res, out = _intrinsics(files, str(mcap), extra=("--topic", "/cam/image", "--every", "2"))
        _check_camera(out, views, 5, res)
    res, _ = _intrinsics(files, str(bag))
    assert "--topic" in _one_line_error(res) and "/other/image" in res.stderr
    res, _ = _intrinsics(files, str(bag), extra=("--topic", "/nope"))
    assert "no image topic /nope" in _one_line_error(res)


# --- inverted prints and the corner fraction -------------------------------------------------------


def test_inverted_print(views: Views, files: dict[str, Path], reference_K: np.ndarray) -> None:
    d = files["dir"] / "inverted"
    d.mkdir(exist_ok=True)
    for i, im in enumerate(views.images):
        cv2.imwrite(str(d / f"i{i:02d}.png"), 255 - im)
    res, out = _intrinsics(files, str(d))
    line = _one_line_error(res)
    assert "looks colour-inverted" in line and "pass --inverted" in line, line
    assert "dictionary" not in line and not out.exists()
    res, out = _intrinsics(files, str(d), extra=("--inverted",))
    _check_camera(out, views, 10, res)
    _same_K(out, reference_K)
    # a normal print read with --inverted says the opposite
    res, _ = _intrinsics(files, str(files["imgs"]), extra=("--inverted",))
    assert "drop --inverted" in _one_line_error(res)


def test_min_corner_fraction(views: Views, files: dict[str, Path]) -> None:
    d = files["dir"] / "partial"
    d.mkdir(exist_ok=True)
    n = SPEC.n_corners
    counts = []
    for i, im in enumerate(views.images):
        cut = im.copy()
        if i % 2:  # half the views lose a part of the board
            found = detect_charuco(im, SPEC)
            xs = np.sort(found.corners_px[:, 0])
            cut[:, : int(xs[int(0.45 * xs.size)])] = 128
        cv2.imwrite(str(d / f"p{i:02d}.png"), cut)
        counts.append(detect_charuco(cut, SPEC).n_corners)
    short = [i for i, c in enumerate(counts) if c < 0.5 * n]
    assert short and all(c >= 0.25 * n for c in counts), counts
    res, out = _intrinsics(files, str(d))
    _check_camera(out, views, 10 - len(short), res)
    for i in short:
        assert f"dropped p{i:02d}.png: {counts[i]} of {n} corners" in res.stderr
    res, out = _intrinsics(files, str(d), extra=("--min-corner-fraction", "0.25"))
    _check_camera(out, views, 10, res)
    assert "dropped" not in res.stderr
    for bad in ("0", "1.5"):
        res, _ = _intrinsics(files, str(d), extra=("--min-corner-fraction", bad))
        assert "--min-corner-fraction" in _one_line_error(res)


# --- warnings ------------------------------------------------------------------------------------


def test_every_intrinsics_warning_is_printed(views: Views, files: dict[str, Path]) -> None:
    # 4 views of the central part of the image: the lens is extrapolated to the rim
    res, out = _intrinsics(files, *[str(files["imgs"] / f"v{i:02d}.png") for i in range(4)])
    assert res.exit_code in (0, 1), res.stderr
    doc = yaml.safe_load(out.read_text())
    warnings = collect_warnings(doc)
    assert warnings, "this capture should hold at least one warning"
    for w in warnings:
        assert f"warning: {w}" in res.stdout
    verdict = next(x for x in res.stdout.splitlines() if " rms " in x)
    lines = res.stdout.splitlines()
    assert lines.index(verdict) < lines.index(f"  warning: {warnings[0]}")


def test_collect_warnings_finds_every_depth() -> None:
    doc = {
        "a": {"warnings": ["one", "two"]},
        "b": [{"warning": "three"}, {"warnings": [{"message": "four"}, "one"]}],
        "c": {"d": {"warnings": []}},
    }
    assert collect_warnings(doc) == ["one", "two", "three", "four"]


# --- hand-eye POSES forms -------------------------------------------------------------------------


def _handeye(files: dict[str, Path], poses: Path, *inputs: str) -> tuple[Any, Path]:
    out = files["dir"] / "he.yaml"
    out.unlink(missing_ok=True)
    res = runner.invoke(
        app,
        [
            "calibrate",
            "handeye",
            "--board",
            str(files["board"]),
            "--intrinsics",
            str(files["cam"]),
            "--setup",
            "eye-in-hand",
            "--poses",
            str(poses),
            "--out",
            str(out),
            *inputs,
        ],
    )
    return res, out


def _check_X(res: Any, out: Path, views: Views) -> None:
    assert res.exit_code == 0, res.stderr
    X = np.array(yaml.safe_load(out.read_text())["T_ee_camera"]["matrix"])
    assert np.linalg.norm(X[:3, 3] - views.X_true[:3, 3]) < 1e-3
    for w in collect_warnings(yaml.safe_load(out.read_text())):
        assert f"warning: {w}" in res.stdout


def test_poses_forms(views: Views, files: dict[str, Path]) -> None:
    d = files["dir"]
    quat_rows, mat_rows, yaml_rows = [], [], []
    for i, T in enumerate(views.T_base_ee):
        t, q = quat_xyzw_from_T(T)
        name = f"imgs/v{i:02d}.png"
        quat_rows.append([name, *t.tolist(), *q.tolist()])
        mat_rows.append([name, *T.reshape(-1).tolist()])
        yaml_rows.append(
            {"image": name, "T_base_ee": {"translation": t.tolist(), "quaternion_xyzw": q.tolist()}}
        )
    with (d / "poses_q.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["image", "x", "y", "z", "qx", "qy", "qz", "qw"])
        w.writerows(quat_rows)
    with (d / "poses_m.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["image", *[f"m{r}{c}" for r in range(4) for c in range(4)]])
        w.writerows(mat_rows)
    (d / "poses_q.yaml").write_text(yaml.safe_dump(yaml_rows))
    for name in ("poses_q.csv", "poses_m.csv", "poses_q.yaml"):
        res, out = _handeye(files, d / name)
        _check_X(res, out, views)
    # a quaternion that is not unit, and a CSV with a wrong header, are one clear line
    bad = [dict(r) for r in yaml_rows]
    bad[3] = {
        "image": bad[3]["image"],
        "T_base_ee": {"translation": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 2]},
    }
    (d / "bad.yaml").write_text(yaml.safe_dump(bad))
    res, out = _handeye(files, d / "bad.yaml")
    assert "entry 3" in _one_line_error(res) and not out.exists()
    (d / "bad.csv").write_text("image,x,y,z\nimgs/v00.png,0,0,0\n")
    res, _ = _handeye(files, d / "bad.csv")
    assert "x,y,z,qx,qy,qz,qw" in _one_line_error(res)


def test_poses_by_timestamp_from_a_video(views: Views, files: dict[str, Path]) -> None:
    path = files["dir"] / "he.avi"
    h, w = views.images[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 1 / PERIOD_S, (w, h), False)
    for im in views.images:
        vw.write(im)
    vw.release()
    rng = np.random.default_rng(3)
    rows = []
    for i, T in enumerate(views.T_base_ee):
        t, q = quat_xyzw_from_T(T)  # robot log times a few ms off the frames'
        rows.append([PERIOD_S * i + rng.uniform(-0.02, 0.02), *t.tolist(), *q.tolist()])
    with (files["dir"] / "log.csv").open("w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["timestamp", "x", "y", "z", "qx", "qy", "qz", "qw"])
        wr.writerows(rows)
    res, out = _handeye(files, files["dir"] / "log.csv", str(path))
    _check_X(res, out, views)
    res, _ = _handeye(files, files["dir"] / "log.csv")
    assert "pass the video or bag" in _one_line_error(res)


# --- stereo streams ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stereo_rig(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("stereo")
    v = render_setup("eye-to-hand", 51, n_poses=6, distance_m=(0.35, 0.5), spread=0.3)
    T_lr = make_T(rvec_to_R([0.0, 0.01, 0.0]), [0.06, 0.0, 0.0])
    right = SimCamera(camera_id="right", model=v.camera, parent="cam", T_parent_camera=T_lr)
    scene = Scene(cameras=(v.scene.cameras[0], right), board=v.scene.board, table_z_m=None)
    rights = [
        render_frame(scene, "right", T, 0.0, np.random.default_rng(i))
        for i, T in enumerate(v.T_base_ee)
    ]
    for name in ("left", "right"):
        write_camera(d / f"{name}.yaml", name, v.camera, "base")
    write_board(
        d / "board.yaml",
        CharucoSpec(
            squares_x=8,
            squares_y=6,
            square_length_m=0.0345,
            marker_length_m=0.026,
            dictionary="DICT_6X6_250",
        ),
    )
    return {"dir": d, "views": v, "rights": rights, "T_lr": T_lr}


def _stereo(rig: dict[str, Any], *args: str, board: str = "board.yaml") -> tuple[Any, Path]:
    d = rig["dir"]
    out = d / "stereo.yaml"
    out.unlink(missing_ok=True)
    res = runner.invoke(
        app,
        [
            "calibrate",
            "stereo",
            "--board",
            str(d / board),
            "--left",
            str(d / "left.yaml"),
            "--right",
            str(d / "right.yaml"),
            "--out",
            str(out),
            *args,
        ],
    )
    return res, out


def test_stereo_from_one_bag_with_jittered_times(stereo_rig: dict[str, Any]) -> None:
    v, rights = stereo_rig["views"], stereo_rig["rights"]
    rng = np.random.default_rng(9)
    left = [(50.0 + PERIOD_S * i, im) for i, im in enumerate(v.images)]
    # the right stream: its own clock jitter (up to 20 ms), and one extra frame first (another
    # view, at no left frame's time): pairing by order would be wrong from the start
    right = [(-0.08 + 50.0, rights[3])] + [
        (50.0 + PERIOD_S * i + rng.uniform(-0.02, 0.02), im) for i, im in enumerate(rights)
    ]
    bag = stereo_rig["dir"] / "pair_mcap"
    write_bag(bag, {"/left/image": left, "/right/image": right}, "mcap", "mono8")
    res, out = _stereo(stereo_rig, str(bag), "--topic", "/left/image", "--topic", "/right/image")
    assert res.exit_code == 0, res.stderr
    doc = yaml.safe_load(out.read_text())
    T = np.array(doc["T_left_right"]["matrix"])
    assert np.linalg.norm(T[:3, 3] - stereo_rig["T_lr"][:3, 3]) < 0.5e-3
    assert doc["n_pairs"] == 6
    for w in collect_warnings(doc):
        assert f"warning: {w}" in res.stdout
    # a skew limit under the jitter loses pairs; one topic for one bag is a clear error
    res, _ = _stereo(
        stereo_rig,
        str(bag),
        "--topic",
        "/left/image",
        "--topic",
        "/right/image",
        "--max-skew-s",
        "0.001",
    )
    assert res.exit_code == 2 and "have no right frame within 0.0010 s" in res.stderr
    res, _ = _stereo(stereo_rig, str(bag), "--topic", "/left/image")
    assert "two --topic" in _one_line_error(res)


def test_stereo_from_two_videos(stereo_rig: dict[str, Any]) -> None:
    v, rights = stereo_rig["views"], stereo_rig["rights"]
    d = stereo_rig["dir"]
    h, w = v.images[0].shape[:2]
    for name, ims in (("l.avi", v.images), ("r.avi", rights)):
        vw = cv2.VideoWriter(str(d / name), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (w, h), False)
        for im in ims:
            vw.write(im)
        vw.release()
    res, out = _stereo(stereo_rig, str(d / "l.avi"), str(d / "r.avi"))
    assert res.exit_code == 0, res.stderr
    T = np.array(yaml.safe_load(out.read_text())["T_left_right"]["matrix"])
    assert np.linalg.norm(T[:3, 3] - stereo_rig["T_lr"][:3, 3]) < 0.5e-3
    res, _ = _stereo(stereo_rig, str(d / "l.avi"))
    assert "two streams" in _one_line_error(res)


def test_stereo_from_two_directories_paired_in_order(stereo_rig: dict[str, Any]) -> None:
    v, rights = stereo_rig["views"], stereo_rig["rights"]
    d = stereo_rig["dir"]
    for side, ims in (("L", v.images), ("R", rights)):
        (d / side).mkdir(exist_ok=True)
        for i, im in enumerate(ims):
            cv2.imwrite(str(d / side / f"{side}{i}.png"), im)
    res, out = _stereo(stereo_rig, str(d / "L"), str(d / "R"))
    assert res.exit_code == 0, res.stderr
    T = np.array(yaml.safe_load(out.read_text())["T_left_right"]["matrix"])
    assert np.linalg.norm(T[:3, 3] - stereo_rig["T_lr"][:3, 3]) < 0.5e-3
    (d / "R" / "R5.png").unlink()  # image lists of different lengths cannot be paired
    res, _ = _stereo(stereo_rig, str(d / "L"), str(d / "R"))
    assert "paired in order" in _one_line_error(res)


def test_every_stereo_warning_is_printed(stereo_rig: dict[str, Any]) -> None:
    # three pairs: too few for a leave-out spread, which the result says (when it carries
    # warnings at all) and the terminal must show under the verdict
    d, v, rights = stereo_rig["dir"], stereo_rig["views"], stereo_rig["rights"]
    rows = []
    for i in range(3):
        cv2.imwrite(str(d / f"wl{i}.png"), v.images[i])
        cv2.imwrite(str(d / f"wr{i}.png"), rights[i])
        rows.append({"left": f"wl{i}.png", "right": f"wr{i}.png"})
    (d / "three.yaml").write_text(yaml.safe_dump(rows))
    res, out = _stereo(stereo_rig, "--pairs", str(d / "three.yaml"))
    assert res.exit_code in (0, 1), res.stderr
    doc = yaml.safe_load(out.read_text())
    warnings = collect_warnings(doc)
    if "warnings" in doc:
        assert warnings, "three pairs should give at least one warning"
    lines = res.stdout.splitlines()
    for w in warnings:
        assert f"  warning: {w}" in lines
        assert lines.index(f"  warning: {w}") > 0 and lines[0].startswith("T_left_right")


# --- a real set: POSES as a robot log CSV -------------------------------------------------------

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
INDUSTRIAL = REAL / "industrial_calibration_charuco_handeye"


@pytest.mark.skipif(
    not INDUSTRIAL.is_dir(), reason=f"the real data set {INDUSTRIAL} is absent (../shared)"
)
def test_real_eye_to_hand_from_a_quaternion_csv(tmp_path: Path) -> None:
    """ROS-Industrial's 16 photos with their x,y,z,qx,qy,qz,qw flange poses, as a CSV."""
    from service.geometry import T_from_quat_xyzw, rotation_angle_rad
    from service.vision.camera import CameraModel

    d = INDUSTRIAL
    with (tmp_path / "poses.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["image", "x", "y", "z", "qx", "qy", "qz", "qw"])
        for e in yaml.safe_load((d / "cal_data.yaml").read_text())["data"]:
            p = yaml.safe_load((d / e["pose"]).read_text())
            w.writerow(
                [str(d / e["image"]), *(p[k] for k in ("x", "y", "z", "qx", "qy", "qz", "qw"))]
            )
    write_board(
        tmp_path / "board.yaml",
        CharucoSpec(
            squares_x=5,
            squares_y=7,
            square_length_m=0.036195,
            marker_length_m=0.018256,
            dictionary="DICT_6X6_250",
        ),
    )
    cam = CameraModel(
        model="pinhole",
        width=1600,
        height=1200,
        K=np.array([[1352.02747, 0, 789.67065], [0, 1356.14287, 627.2995], [0, 0, 1]]),
        dist=np.zeros(5),
    )
    write_camera(tmp_path / "cam.yaml", "mako", cam, "base")
    out = tmp_path / "he.yaml"
    res = runner.invoke(
        app,
        [
            "calibrate",
            "handeye",
            "--board",
            str(tmp_path / "board.yaml"),
            "--intrinsics",
            str(tmp_path / "cam.yaml"),
            "--setup",
            "eye-to-hand",
            "--poses",
            str(tmp_path / "poses.csv"),
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.stderr
    assert "from 14 poses" in res.stdout and res.stderr.count("dropped ") == 2
    doc = yaml.safe_load(out.read_text())
    X = np.array(doc["T_base_camera"]["matrix"])
    # the leave-out spread of this real set is several times what corner noise explains
    # (measured 4.0x for T_base_camera): the result says so, and so must the terminal
    warnings = collect_warnings(doc)
    if "warnings" in doc:
        assert warnings, "this real set's result should hold a warning"
    lines = res.stdout.splitlines()
    for w in warnings:
        assert f"  warning: {w}" in lines
    guess = T_from_quat_xyzw(
        [-0.019646, 1.27843, 0.283965], [-0.048080, -0.558686, 0.827604, -0.025104]
    )
    # upstream's initial guess (README: Calwatch lands ~10 mm and 0.2 deg from it)
    assert np.linalg.norm(X[:3, 3] - guess[:3, 3]) < 0.02
    assert np.degrees(rotation_angle_rad(X[:3, :3], guess[:3, :3])) < 1.0
