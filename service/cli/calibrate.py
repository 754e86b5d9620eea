"""``calwatch calibrate intrinsics|handeye|stereo``: offline calibration from image files.

Exit codes: 0 success, 1 a calibration that ran but failed its quality gate (intrinsics rms
above the suspect limit; hand-eye held-out errors over their limits; stereo square length off),
2 bad input, with one line saying what to fix.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import typer

from service.cli._common import EXIT_QUALITY, fail, write_atomic

app = typer.Typer(
    no_args_is_help=True, help="Offline ChArUco calibration: intrinsics, hand-eye, stereo."
)

T = TypeVar("T")


@contextmanager
def _bad_input() -> Iterator[None]:
    """Every expected error becomes one line and exit 2."""
    from service.errors import BadInput

    try:
        yield
    except BadInput as e:
        fail(e.message)
    except ValueError as e:
        fail(str(e))


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        fail(f"{what} {path} does not exist")
    except (OSError, UnicodeDecodeError) as e:
        fail(f"cannot read {what} {path}: {e}")


def _yaml(path: Path, what: str) -> Any:
    import yaml

    try:
        return yaml.safe_load(_read_text(path, what))
    except yaml.YAMLError as e:
        first = str(e).splitlines()[0] if str(e) else "parse error"
        fail(f"{what} {path} is not valid YAML: {first}")


def _board(path: Path) -> Any:
    from pydantic import ValidationError

    from service.config.models import BoardConfig

    data = _yaml(path, "board file")
    if isinstance(data, dict) and "board" in data and isinstance(data["board"], dict):
        data = data["board"]
    if not isinstance(data, dict):
        fail(
            f"board file {path} must hold the board keys (squares_x, squares_y, square_length, ...)"
        )
    try:
        return BoardConfig.model_validate(data).spec()
    except ValidationError as e:
        err = e.errors()[0]
        key = ".".join(str(x) for x in err["loc"]) or "board"
        fail(f"board file {path}: {key}: {err['msg']}")


def _image(path: Path) -> Any:
    from service.errors import InvalidImage
    from service.vision.charuco import decode_image

    try:
        data = path.read_bytes()
    except FileNotFoundError:
        fail(f"image {path} does not exist")
    except OSError as e:
        fail(f"cannot read image {path}: {e}")
    try:
        return decode_image(data, name=str(path))
    except InvalidImage as e:
        fail(e.message)


def _progress(items: Sequence[T], label: str, fn: Callable[[T], Any]) -> list[Any]:
    """Apply ``fn`` to every item with a rich progress bar on stderr (work over a second)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    out: list[Any] = []
    console = Console(stderr=True)
    with Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=not console.is_terminal,
    ) as bar:
        task = bar.add_task(label, total=len(items))
        for it in items:
            out.append(fn(it))
            bar.advance(task)
    return out


def _pose_matrix(node: Any, where: str) -> Any:
    import numpy as np

    from service.geometry import GeometryError, validate_T

    if isinstance(node, dict) and "matrix" in node:
        node = node["matrix"]
    try:
        return validate_T(np.asarray(node, dtype=np.float64))
    except (GeometryError, ValueError, TypeError) as e:
        fail(f"{where}: T_base_ee must be {{matrix: 4x4 rigid transform}} ({e})")


def _camera_file(path: Path) -> Any:
    """A camera file in any of the three formats; a ROS file's odd camera_name falls back to
    the file name as the id."""
    import re

    from service.calibration.formats import load_camera_file
    from service.errors import BadInput

    text = _read_text(path, "camera file")
    try:
        return load_camera_file(text)
    except BadInput as e:
        if "camera id" not in e.message:
            fail(f"camera file {path}: {e.message}")
    stem = re.sub(r"[^a-z0-9_-]", "_", path.stem.lower()).strip("_-") or "camera"
    with _bad_input():
        return load_camera_file(text, camera_id=stem[:64])
    raise AssertionError("unreachable")


@app.command("intrinsics")
def intrinsics(
    images: list[Path] = typer.Argument(..., help="ChArUco images (PNG, JPEG, ...)."),
    board: Path = typer.Option(..., "--board", help="BOARD.yaml: the rig config's board keys."),
    camera_id: str = typer.Option(..., "--camera-id", help="Id of the camera calibrated."),
    serial: str = typer.Option("", "--serial", help="Camera serial number."),
    model: str = typer.Option("pinhole", "--model", help="pinhole (5), rational (8), fisheye (4)."),
    out: Path = typer.Option(..., "--out", help="Where to write the calibration."),
    fmt: str = typer.Option("calwatch", "--format", help="calwatch, ros or opencv."),
    report: Path | None = typer.Option(None, "--report", help="Also write an HTML report."),
) -> None:
    """ChArUco intrinsics: frames with fewer than half the corners are dropped and listed."""
    from service.calibration.formats import FORMATS, dump_camera, to_calwatch_yaml
    from service.calibration.intrinsics import PARAM_NAMES, calibrate_intrinsics
    from service.calibration.model import ID_PATTERN
    from service.vision.charuco import detect_charuco, drop_reason

    if model not in PARAM_NAMES:
        fail(f"--model must be pinhole, rational or fisheye, got {model!r}")
    if fmt not in FORMATS:
        fail(f"--format must be calwatch, ros or opencv, got {fmt!r}")
    if not ID_PATTERN.match(camera_id):
        fail(f"--camera-id {camera_id!r} must match {ID_PATTERN.pattern}")
    spec = _board(board)
    imgs = _progress(images, "reading images", _image)
    with _bad_input():
        from service.vision.charuco import CharucoFrames, DroppedFrame

        dets = _progress(imgs, "detecting board", lambda im: detect_charuco(im, spec))
        kept, dropped, idx, names = [], [], [], []
        size = None
        for i, (p, d) in enumerate(zip(images, dets, strict=True)):
            why = drop_reason(d, spec, 0.5)
            if why is None and size is not None and d.image_size != size:
                why = f"image size {d.image_size} differs from the first frame's {size}"
            if why is not None:
                dropped.append(DroppedFrame(index=i, name=p.name, reason=why))
                continue
            size = d.image_size
            kept.append(d)
            idx.append(i)
            names.append(p.name)
        frames = CharucoFrames(
            indices=tuple(idx),
            names=tuple(names),
            detections=tuple(kept),
            dropped=tuple(dropped),
            image_size=size,
        )
        result = calibrate_intrinsics(frames, spec, model)  # type: ignore[arg-type]
        cal = result.to_calibration(camera_id, serial=serial)
    summary = result.to_json()
    text = (
        to_calwatch_yaml(cal, extra={"calibration": _plain(summary)})
        if fmt == "calwatch"
        else dump_camera(cal, fmt)  # type: ignore[arg-type]
    )
    write_atomic(out, text)
    if report is not None:
        from service.calibration.report import intrinsics_report, render_html

        write_atomic(report, render_html(intrinsics_report(result, camera_id)))
    for r in result.rejected:
        typer.echo(f"dropped {r.name}: {r.reason}", err=True)
    cov = result.coverage
    typer.echo(
        f"{camera_id}: rms {result.rms_px:.3f} px ({result.verdict}; good < "
        f"{result.config.good_px} px, suspect > {result.config.suspect_px} px), "
        f"{len(result.names)} views, {len(result.rejected)} dropped, coverage "
        f"{100 * cov.fraction:.0f} % of the image"
        f"{'' if cov.centre_covered else ' (centre not covered)'}"
    )
    for n, e in zip(result.names, result.per_view_rms_px, strict=True):
        typer.echo(f"  {n}: {e:.3f} px")
    if result.verdict == "suspect":
        raise typer.Exit(EXIT_QUALITY)


def _plain(x: Any) -> Any:
    return json.loads(json.dumps(x))


@app.command("handeye")
def handeye(
    board: Path = typer.Option(..., "--board", help="BOARD.yaml: the rig config's board keys."),
    intrinsics_file: Path = typer.Option(..., "--intrinsics", help="CAM.yaml (calwatch or ROS)."),
    setup: str = typer.Option(..., "--setup", help="eye-in-hand or eye-to-hand."),
    poses: Path = typer.Option(..., "--poses", help="POSES.yaml: [{image, T_base_ee}, ...]."),
    out: Path = typer.Option(..., "--out", help="Where to write the result."),
    method: str = typer.Option(
        "auto", "--method", help="auto, tsai, park, horaud, andreff, daniilidis."
    ),
    holdout: int = typer.Option(
        0, "--holdout", min=0, help="Poses kept out of the solve to validate."
    ),
) -> None:
    """Hand-eye: T_ee_camera (eye-in-hand) or T_base_camera (eye-to-hand) with uncertainties."""
    import numpy as np
    import yaml

    from service.calibration.handeye import HAND_EYE_METHODS, calibrate_handeye
    from service.calibration.rig import RigSolution, RigView
    from service.calibration.validation import view_errors
    from service.vision.charuco import detect_charuco, drop_reason

    if setup not in ("eye-in-hand", "eye-to-hand"):
        fail(f"--setup must be eye-in-hand or eye-to-hand, got {setup!r}")
    if method != "auto" and method not in HAND_EYE_METHODS:
        fail(f"--method must be auto or one of {', '.join(HAND_EYE_METHODS)}, got {method!r}")
    spec = _board(board)
    cal = _camera_file(intrinsics_file)
    doc = _yaml(poses, "poses file")
    if isinstance(doc, dict) and "poses" in doc:
        doc = doc["poses"]
    if not isinstance(doc, list) or not doc:
        fail(f"poses file {poses} must be a list of {{image: path, T_base_ee: pose}}")
    entries: list[tuple[Path, Any]] = []
    for k, e in enumerate(doc):
        if not isinstance(e, dict) or "image" not in e or "T_base_ee" not in e:
            fail(f"poses file {poses}: entry {k} needs image and T_base_ee")
        entries.append((poses.parent / str(e["image"]), _pose_matrix(e["T_base_ee"], f"entry {k}")))
    imgs = _progress([p for p, _ in entries], "reading images", _image)
    cam = cal.intrinsics
    with _bad_input():
        dets = _progress(imgs, "detecting board", lambda im: detect_charuco(im, spec))
        good: list[tuple[str, Any, Any]] = []
        for (p, T), d in zip(entries, dets, strict=True):
            why = drop_reason(d, spec, 0.5)
            if why is None and d.image_size != (cam.width, cam.height):
                why = (
                    f"image is {d.image_size[0]}x{d.image_size[1]} but the intrinsics are for "
                    f"{cam.width}x{cam.height}"
                )
            if why is not None:
                typer.echo(f"dropped {p.name}: {why}", err=True)
                continue
            good.append((p.name, T, d))
        if holdout >= len(good):
            fail(f"--holdout {holdout} leaves no pose to solve from ({len(good)} usable)")
        # Held-out poses are spread over the sequence, not its tail.
        hold_idx = (
            set(np.linspace(0, len(good) - 1, holdout).round().astype(int).tolist())
            if holdout
            else set()
        )
        solve = [g for i, g in enumerate(good) if i not in hold_idx]
        held = [g for i, g in enumerate(good) if i in hold_idx]
        result = calibrate_handeye(
            [T for _, T, _ in solve],
            [d for _, _, d in solve],
            cam,
            spec,
            setup=setup,  # type: ignore[arg-type]
            method=method,
        )
    doc_out: dict[str, Any] = {"camera_id": cal.camera_id, **_plain(result.to_json())}
    doc_out["views"] = [n for n, _, _ in solve]
    gate_failed = False
    if held:
        parent = "ee" if setup == "eye-in-hand" else "base"
        from service.calibration.model import CameraCalibration

        sol = RigSolution(
            cameras={
                cal.camera_id: CameraCalibration(
                    camera_id=cal.camera_id,
                    serial=cal.serial,
                    intrinsics=cam,
                    parent=parent,
                    T_parent_camera=result.X,
                )
            },
            board_parent="base" if setup == "eye-in-hand" else "ee",
            T_bparent_board=result.Z,
        )
        rows = []
        for i, (n, T, d) in enumerate(held):
            e_px, e_m = view_errors(
                sol, RigView(camera_id=cal.camera_id, pose=i, detection=d), T, spec
            )
            rows.append(
                {
                    "image": n,
                    "rms_px": float(np.sqrt(np.mean(e_px**2))),
                    "mean_mm": float(np.mean(e_m) * 1000),
                }
            )
        doc_out["holdout"] = rows
        mean_px = float(np.mean([r["rms_px"] for r in rows]))
        gate_failed = mean_px >= 3.0
    write_atomic(out, yaml.safe_dump(doc_out, sort_keys=False, default_flow_style=None, width=100))
    xt = result.X[:3, 3] * 1000
    typer.echo(
        f"{result.x_name} t = ({xt[0]:.2f}, {xt[1]:.2f}, {xt[2]:.2f}) mm "
        f"+- {result.sigma_translation_mm:.2f} mm, +- {result.sigma_rotation_deg:.3f} deg (1 sigma); "
        f"rms {result.rms_px:.3f} px from {len(solve)} poses, initial {result.method}"
    )
    for r in doc_out.get("holdout", []):
        typer.echo(f"  held out {r['image']}: {r['rms_px']:.3f} px, {r['mean_mm']:.3f} mm")
    if gate_failed:
        typer.echo(
            "held-out projection error is 3 px or more: the calibration is not usable", err=True
        )
        raise typer.Exit(EXIT_QUALITY)


@app.command("stereo")
def stereo(
    board: Path = typer.Option(..., "--board", help="BOARD.yaml: the rig config's board keys."),
    left: Path = typer.Option(..., "--left", help="Left camera CAM.yaml."),
    right: Path = typer.Option(..., "--right", help="Right camera CAM.yaml."),
    pairs: Path = typer.Option(
        ..., "--pairs", help="PAIRS.yaml: [{left: path, right: path}, ...]."
    ),
    out: Path = typer.Option(..., "--out", help="Where to write the result."),
) -> None:
    """Stereo extrinsics T_left_right with fixed intrinsics, and the square-length check."""
    import yaml

    from service.calibration.stereo import stereo_calibrate
    from service.vision.charuco import detect_charuco

    spec = _board(board)
    lcal, rcal = _camera_file(left), _camera_file(right)
    doc = _yaml(pairs, "pairs file")
    if not isinstance(doc, list) or not doc:
        fail(f"pairs file {pairs} must be a list of {{left: path, right: path}}")
    paths: list[tuple[Path, Path]] = []
    for k, e in enumerate(doc):
        if not isinstance(e, dict) or "left" not in e or "right" not in e:
            fail(f"pairs file {pairs}: entry {k} needs left and right")
        paths.append((pairs.parent / str(e["left"]), pairs.parent / str(e["right"])))
    flat = [p for pair in paths for p in pair]
    imgs = _progress(flat, "reading images", _image)
    with _bad_input():
        dets = _progress(imgs, "detecting board", lambda im: detect_charuco(im, spec))
        det_pairs = [(dets[2 * i], dets[2 * i + 1]) for i in range(len(paths))]
        result = stereo_calibrate(lcal.intrinsics, rcal.intrinsics, det_pairs, spec)
    doc_out = {"left": lcal.camera_id, "right": rcal.camera_id, **_plain(result.to_json())}
    write_atomic(out, yaml.safe_dump(doc_out, sort_keys=False, default_flow_style=None, width=100))
    sq = result.square
    typer.echo(
        f"T_left_right baseline {result.baseline_m * 1000:.2f} mm, rms {result.rms_px:.3f} px "
        f"from {result.n_pairs} pairs; square {sq.measured_m * 1000:.3f} mm vs "
        f"{sq.expected_m * 1000:.3f} mm ({sq.diagnosis})"
    )
    if not sq.passed:
        raise typer.Exit(EXIT_QUALITY)
