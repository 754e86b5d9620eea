"""``calwatch calibrate intrinsics|handeye|stereo``: offline calibration from captures.

Inputs (see :mod:`service.cli.calibrate_inputs`): image files, directories, globs, video files,
ROS 1/2 bags and MCAP files. ``--min-corner-fraction`` sets which frames are kept (the rest are
dropped and listed); ``--inverted`` reads a white-on-black print, and a view with no marker is
tried inverted on its own so the error can say the print looks inverted. Every warning the
result holds is printed with the verdict.

Exit codes: 0 success, 1 a calibration that ran but failed its quality gate (intrinsics rms
above the suspect limit; hand-eye held-out errors over their limits; stereo square length off),
2 bad input, with one line saying what to fix.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import typer

from service.cli._common import EXIT_QUALITY, Group, fail, write_atomic

if TYPE_CHECKING:
    from service.cli.calibrate_inputs import Frame, Sampling, Source
    from service.vision.charuco import CharucoDetection
    from service.vision.targets import CharucoSpec

app = typer.Typer(
    cls=Group,
    no_args_is_help=True,
    help="Offline ChArUco calibration: intrinsics, hand-eye, stereo.",
)

T = TypeVar("T")

_INPUTS_HELP = (
    "Image files, directories of images, quoted globs ('caps/*.png'), video files, "
    "ROS 1 .bag, ROS 2 bag directories or .db3/.mcap files."
)
_FRACTION_HELP = "Frames showing fewer than this fraction of the board's corners are dropped."
_INVERTED_HELP = "The board is printed white on black: invert each image before detection."
_TOPIC_HELP = "Image topic of a bag or MCAP file (sensor_msgs/Image or CompressedImage)."
_EVERY_HELP = "Read every N-th frame (of each video, bag or image list)."
_FPS_HELP = "Of a video or bag, read F frames per second."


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


def _progress(
    items: Iterable[T], label: str, fn: Callable[[T], Any], total: int | None
) -> list[Any]:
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
        task = bar.add_task(label, total=total)
        for it in items:
            out.append(fn(it))
            bar.advance(task)
    return out


def _camera_file(path: Path) -> Any:
    """A camera file in any format the formats module reads; a ROS file's odd camera_name
    falls back to the file name as the id."""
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


def _plain(x: Any) -> Any:
    return json.loads(json.dumps(x))


# --- reading and detecting -------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class Seen:
    """The board as detected in one frame; ``inverted_hint``: the frame shows no marker as read
    but does when the opposite inversion is tried (the print's polarity is the other one)."""

    name: str
    timestamp_s: float | None
    path: Path | None
    det: CharucoDetection = field(repr=False)
    inverted_hint: bool


def _sampling(every: int, fps: float | None) -> Sampling:
    from service.cli.calibrate_inputs import Sampling

    with _bad_input():
        return Sampling(every=every, fps=fps)
    raise AssertionError("unreachable")


def _sources(inputs: Sequence[str]) -> list[Source]:
    from service.cli.calibrate_inputs import resolve_sources

    with _bad_input():
        return resolve_sources(inputs)
    raise AssertionError("unreachable")


def _detect_frames(
    frames: Iterable[Frame], spec: CharucoSpec, inverted: bool, label: str, total: int | None
) -> list[Seen]:
    """Detect the board in every frame (read lazily); keep detections, not images."""
    from service.vision.charuco import detect_charuco

    def one(f: Frame) -> Seen:
        det = detect_charuco(f.image, spec, inverted=inverted)
        # no marker as read: does the opposite reading show the board? (looks_inverted's test,
        # without detecting the same reading twice)
        hint = det.n_markers == 0 and (
            detect_charuco(f.image, spec, inverted=not inverted).n_markers > 0
        )
        return Seen(
            name=f.name, timestamp_s=f.timestamp_s, path=f.path, det=det, inverted_hint=hint
        )

    with _bad_input():
        return _progress(frames, label, one, total)
    raise AssertionError("unreachable")


def _detect_sources(
    sources: Sequence[Source],
    spec: CharucoSpec,
    *,
    topic: str | None,
    sampling: Sampling,
    inverted: bool,
) -> list[Seen]:
    from service.cli.calibrate_inputs import count_hint, source_frames

    out: list[Seen] = []
    for s in sources:
        if topic is not None and s.kind != "bag":
            fail(f"--topic is for bags and MCAP files; {s.label} is not one")
        total = count_hint(s, sampling)
        label = f"detecting board ({s.label})" if len(sources) > 1 else "detecting board"
        out.extend(
            _detect_frames(
                source_frames(s, topic=topic, sampling=sampling), spec, inverted, label, total
            )
        )
    return out


def _inversion_hint(inverted: bool) -> str:
    if inverted:
        return (
            "the image without inversion shows it: the print looks normal (black on white), "
            "drop --inverted"
        )
    return (
        "the inverted image shows it: the print looks colour-inverted (white on black), "
        "pass --inverted"
    )


def _drop_reason(s: Seen, spec: CharucoSpec, fraction: float, inverted: bool) -> str | None:
    from service.vision.charuco import drop_reason

    if s.inverted_hint:
        return f"no {spec.dictionary} marker of the board found, but {_inversion_hint(inverted)}"
    return drop_reason(s.det, spec, fraction)


def _fail_if_inverted(seen: Sequence[Seen], n_kept: int, inverted: bool) -> None:
    """Nothing usable and the frames look inverted: say that, not that the spec is wrong."""
    hinted = sum(s.inverted_hint for s in seen)
    if hinted and n_kept == 0:
        fail(
            f"no frame is usable: in {hinted} of {len(seen)} no marker of the board is found as "
            f"read, but {_inversion_hint(inverted)}"
        )


def _check_fraction(fraction: float) -> None:
    if not 0.0 < fraction <= 1.0:
        fail(f"--min-corner-fraction must be above 0 and at most 1, got {fraction:g}")


# --- warnings ------------------------------------------------------------------------------------


def collect_warnings(doc: Any) -> list[str]:
    """Every warning a result's JSON holds: the strings of any ``warnings`` list (or the
    ``message`` of a warning object) and of any ``warning`` string, at any depth, in document
    order, each once."""
    out: list[str] = []

    def walk(x: Any) -> None:
        if isinstance(x, dict):
            for k, v in x.items():
                if k == "warnings" and isinstance(v, list):
                    for w in v:
                        if isinstance(w, str):
                            out.append(w)
                        elif isinstance(w, dict) and isinstance(w.get("message"), str):
                            out.append(w["message"])
                        else:
                            walk(w)
                elif k == "warning" and isinstance(v, str):
                    out.append(v)
                else:
                    walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(doc)
    return [w for w in dict.fromkeys(out) if w.strip()]


def _echo_warnings(doc: Any) -> None:
    """Print every warning of ``doc`` under the verdict line (stdout, with it)."""
    for w in collect_warnings(doc):
        typer.echo(f"  warning: {w}")


# --- intrinsics ----------------------------------------------------------------------------------


@app.command("intrinsics")
def intrinsics(
    inputs: list[str] = typer.Argument(..., help=_INPUTS_HELP, metavar="INPUTS"),
    board: Path = typer.Option(..., "--board", help="BOARD.yaml: the rig config's board keys."),
    camera_id: str = typer.Option(..., "--camera-id", help="Id of the camera calibrated."),
    serial: str = typer.Option("", "--serial", help="Camera serial number."),
    model: str = typer.Option("pinhole", "--model", help="pinhole (5), rational (8), fisheye (4)."),
    out: Path = typer.Option(..., "--out", help="Where to write the calibration."),
    fmt: str = typer.Option("calwatch", "--format", help="calwatch, ros, opencv, kalibr or mrcal."),
    report: Path | None = typer.Option(None, "--report", help="Also write an HTML report."),
    topic: str | None = typer.Option(None, "--topic", help=_TOPIC_HELP),
    every: int = typer.Option(1, "--every", help=_EVERY_HELP),
    fps: float | None = typer.Option(None, "--fps", help=_FPS_HELP),
    min_corner_fraction: float = typer.Option(0.5, "--min-corner-fraction", help=_FRACTION_HELP),
    inverted: bool = typer.Option(False, "--inverted", help=_INVERTED_HELP),
) -> None:
    """ChArUco intrinsics: frames with too few corners are dropped and listed."""
    from service.calibration.formats import FORMATS, dump_camera, to_calwatch_yaml
    from service.calibration.intrinsics import (
        PARAM_NAMES,
        IntrinsicsConfig,
        calibrate_intrinsics,
    )
    from service.calibration.model import ID_PATTERN
    from service.vision.charuco import CharucoFrames, DroppedFrame

    if model not in PARAM_NAMES:
        fail(f"--model must be pinhole, rational or fisheye, got {model!r}")
    if fmt not in FORMATS:
        fail(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if not ID_PATTERN.match(camera_id):
        fail(f"--camera-id {camera_id!r} must match {ID_PATTERN.pattern}")
    _check_fraction(min_corner_fraction)
    sampling = _sampling(every, fps)
    spec = _board(board)
    sources = _sources(inputs)
    seen = _detect_sources(sources, spec, topic=topic, sampling=sampling, inverted=inverted)
    kept, dropped, idx, names = [], [], [], []
    size = None
    for i, s in enumerate(seen):
        why = _drop_reason(s, spec, min_corner_fraction, inverted)
        if why is None and size is not None and s.det.image_size != size:
            why = f"image size {s.det.image_size} differs from the first frame's {size}"
        if why is not None:
            dropped.append(DroppedFrame(index=i, name=s.name, reason=why))
            continue
        size = s.det.image_size
        kept.append(s.det)
        idx.append(i)
        names.append(s.name)
    _fail_if_inverted(seen, len(kept), inverted)
    with _bad_input():
        frames = CharucoFrames(
            indices=tuple(idx),
            names=tuple(names),
            detections=tuple(kept),
            dropped=tuple(dropped),
            image_size=size,
        )
        config = IntrinsicsConfig(min_corner_fraction=min_corner_fraction)
        result = calibrate_intrinsics(frames, spec, model, config=config)  # type: ignore[arg-type]
        cal = result.to_calibration(camera_id, serial=serial)
    summary = result.to_json()
    with _bad_input():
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
    _echo_warnings(summary)
    for n, e in zip(result.names, result.per_view_rms_px, strict=True):
        typer.echo(f"  {n}: {e:.3f} px")
    if result.verdict == "suspect":
        raise typer.Exit(EXIT_QUALITY)


# --- hand-eye ------------------------------------------------------------------------------------


def _match_poses(
    entries: Sequence[Any],
    poses: Path,
    seen: Sequence[Seen] | None,
    max_skew_s: float | None,
) -> list[tuple[Any, Seen | None, Path | None]]:
    """Pair each POSES row with its frame: (entry, seen or None, image path to read or None)."""
    from service.cli.calibrate_inputs import default_max_skew_s

    if seen is None:
        out: list[tuple[Any, Seen | None, Path | None]] = []
        for e in entries:
            if e.image is None:
                fail(
                    f"poses file {poses}: row {e.row} gives a timestamp; pass the video or bag "
                    "it refers to as INPUTS"
                )
            out.append((e, None, poses.parent / e.image))
        return out
    by_name = {s.name: s for s in seen}
    by_path = {s.path.resolve(): s for s in seen if s.path is not None and s.timestamp_s is None}
    timed = [s for s in seen if s.timestamp_s is not None]
    skew = max_skew_s
    if any(e.timestamp_s is not None for e in entries) and skew is None:
        with _bad_input():
            skew = default_max_skew_s([s.timestamp_s for s in timed])  # type: ignore[misc]
    res: list[tuple[Any, Seen | None, Path | None]] = []
    for e in entries:
        s: Seen | None = None
        if e.image is not None:
            s = by_name.get(e.image) or by_path.get((poses.parent / e.image).resolve())
            if s is None:
                fail(f"poses file {poses}: row {e.row}: no input frame is {e.image}")
        else:
            if not timed:
                fail(f"poses file {poses}: row {e.row} gives a timestamp; no input has times")
            best = min(timed, key=lambda x: abs(x.timestamp_s - e.timestamp_s))  # type: ignore[operator]
            assert skew is not None and best.timestamp_s is not None
            if abs(best.timestamp_s - e.timestamp_s) > skew:
                fail(
                    f"poses file {poses}: row {e.row} at {e.timestamp_s:.6f} s has no frame "
                    f"within {skew:.4f} s (nearest {best.name}); raise --max-skew-s"
                )
            s = best
        res.append((e, s, None))
    return res


@app.command("handeye")
def handeye(
    inputs: list[str] | None = typer.Argument(
        None,
        help="Optional: the video, bag or images POSES refers to by frame name or timestamp "
        "(without them, POSES names image files).",
        metavar="INPUTS",
    ),
    board: Path = typer.Option(..., "--board", help="BOARD.yaml: the rig config's board keys."),
    intrinsics_file: Path = typer.Option(..., "--intrinsics", help="CAM file, any format."),
    setup: str = typer.Option(..., "--setup", help="eye-in-hand or eye-to-hand."),
    poses: Path = typer.Option(
        ..., "--poses", help="POSES.yaml [{image, T_base_ee}, ...] or POSES.csv."
    ),
    out: Path = typer.Option(..., "--out", help="Where to write the result."),
    method: str = typer.Option(
        "auto", "--method", help="auto, tsai, park, horaud, andreff, daniilidis."
    ),
    holdout: int = typer.Option(
        0, "--holdout", min=0, help="Poses kept out of the solve to validate."
    ),
    topic: str | None = typer.Option(None, "--topic", help=_TOPIC_HELP),
    every: int = typer.Option(1, "--every", help=_EVERY_HELP),
    fps: float | None = typer.Option(None, "--fps", help=_FPS_HELP),
    max_skew_s: float | None = typer.Option(
        None, "--max-skew-s", help="Timestamp rows: farthest frame allowed (default half a frame)."
    ),
    min_corner_fraction: float = typer.Option(0.5, "--min-corner-fraction", help=_FRACTION_HELP),
    inverted: bool = typer.Option(False, "--inverted", help=_INVERTED_HELP),
    fk_accuracy_mm: float = typer.Option(
        0.1, "--fk-accuracy-mm", help="The robot's FK accuracy, 1 sigma per axis, in mm."
    ),
    fk_accuracy_deg: float = typer.Option(
        0.01, "--fk-accuracy-deg", help="The robot's FK accuracy, 1 sigma per axis, in degrees."
    ),
    leave_out: int | None = typer.Option(
        None,
        "--leave-out",
        min=0,
        help="Poses per group of the leave-k-out spread (default: 1 up to 20 poses; 0: none).",
    ),
    resolve_leave_out: bool = typer.Option(
        False, "--resolve-leave-out", help="Re-solve every leave-out group (slower, exact)."
    ),
) -> None:
    """Hand-eye: T_ee_camera (eye-in-hand) or T_base_camera (eye-to-hand) with uncertainties."""
    import numpy as np
    import yaml

    from service.calibration.handeye import HAND_EYE_METHODS, calibrate_handeye
    from service.calibration.rig import RigSolution, RigView
    from service.calibration.validation import view_errors
    from service.cli.calibrate_inputs import Frame, read_image_file, read_poses

    if setup not in ("eye-in-hand", "eye-to-hand"):
        fail(f"--setup must be eye-in-hand or eye-to-hand, got {setup!r}")
    if method != "auto" and method not in HAND_EYE_METHODS:
        fail(f"--method must be auto or one of {', '.join(HAND_EYE_METHODS)}, got {method!r}")
    _check_fraction(min_corner_fraction)
    if max_skew_s is not None and not max_skew_s > 0:
        fail(f"--max-skew-s must be above 0, got {max_skew_s:g}")
    sampling = _sampling(every, fps)
    spec = _board(board)
    cal = _camera_file(intrinsics_file)
    with _bad_input():
        entries = read_poses(poses)
    seen_in: list[Seen] | None = None
    if inputs:
        sources = _sources(inputs)
        seen_in = _detect_sources(sources, spec, topic=topic, sampling=sampling, inverted=inverted)
    elif topic is not None:
        fail("--topic needs a bag or MCAP file as INPUTS")
    matched = _match_poses(entries, poses, seen_in, max_skew_s)
    to_read = [(k, p) for k, (_, s, p) in enumerate(matched) if s is None and p is not None]

    def files() -> Iterator[Frame]:  # read one at a time: only detections are kept
        for _, p in to_read:
            yield Frame(name=p.name, image=read_image_file(p), timestamp_s=None, path=p)

    fresh = _detect_frames(files(), spec, inverted, "reading and detecting", len(to_read))
    fresh_by_k = {k: s for (k, _), s in zip(to_read, fresh, strict=True)}
    pairs = [(e, s if s is not None else fresh_by_k[k]) for k, (e, s, _) in enumerate(matched)]
    all_seen = [s for _, s in pairs]
    cam = cal.intrinsics
    good: list[tuple[str, Any, Any]] = []
    for e, s in pairs:
        why = _drop_reason(s, spec, min_corner_fraction, inverted)
        if why is None and s.det.image_size != (cam.width, cam.height):
            why = (
                f"image is {s.det.image_size[0]}x{s.det.image_size[1]} but the intrinsics are "
                f"for {cam.width}x{cam.height}"
            )
        if why is not None:
            typer.echo(f"dropped {s.name}: {why}", err=True)
            continue
        good.append((s.name, e.T_base_ee, s.det))
    _fail_if_inverted(all_seen, len(good), inverted)
    with _bad_input():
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
            robot_sigma_mm=fk_accuracy_mm,
            robot_sigma_deg=fk_accuracy_deg,
            leave_out=leave_out,
            resolve_leave_out=resolve_leave_out,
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
        mean_px = float(np.mean(np.array([r["rms_px"] for r in rows], dtype=np.float64)))
        gate_failed = mean_px >= 3.0
    write_atomic(out, yaml.safe_dump(doc_out, sort_keys=False, default_flow_style=None, width=100))
    xt = result.X[:3, 3] * 1000
    typer.echo(
        f"{result.x_name} t = ({xt[0]:.2f}, {xt[1]:.2f}, {xt[2]:.2f}) mm "
        f"+- {result.sigma_translation_mm:.2f} mm, +- {result.sigma_rotation_deg:.3f} deg (1 sigma); "
        f"rms {result.rms_px:.3f} px from {len(solve)} poses, initial {result.method}"
    )
    _echo_warnings(doc_out)
    for r in doc_out.get("holdout", []):
        typer.echo(f"  held out {r['image']}: {r['rms_px']:.3f} px, {r['mean_mm']:.3f} mm")
    if gate_failed:
        typer.echo(
            "held-out projection error is 3 px or more: the calibration is not usable", err=True
        )
        raise typer.Exit(EXIT_QUALITY)


# --- stereo --------------------------------------------------------------------------------------


def _stereo_streams(
    inputs: Sequence[str],
    topics: Sequence[str],
    spec: CharucoSpec,
    sampling: Sampling,
    inverted: bool,
    max_skew_s: float | None,
) -> list[tuple[Seen, Seen]]:
    """Left and right streams from INPUTS, paired by time (or by order for image lists)."""
    from service.cli.calibrate_inputs import default_max_skew_s, match_by_time

    sources = _sources(inputs)
    if len(topics) > 2:
        fail(f"--topic is given {len(topics)} times: give one per camera (left, then right)")
    streams: list[tuple[Source, str | None]]
    if len(sources) == 1 and sources[0].kind == "bag":
        if len(topics) != 2:
            fail(
                "one bag for a stereo pair needs two --topic options: the left's, then the right's"
            )
        streams = [(sources[0], topics[0]), (sources[0], topics[1])]
    elif len(sources) == 2:
        t: list[str | None] = (
            list(topics) if len(topics) == 2 else [topics[0]] * 2 if topics else [None, None]
        )
        streams = [(sources[0], t[0]), (sources[1], t[1])]
    else:
        fail(
            f"stereo takes two streams (left, then right: videos, bags, directories or quoted "
            f"globs) or one bag with two --topic, got {len(sources)} inputs; or use --pairs"
        )
    sides: list[list[Seen]] = []
    for side, (src, tp) in zip(("left", "right"), streams, strict=True):
        if tp is not None and src.kind != "bag":
            fail(f"--topic is for bags and MCAP files; {src.label} is not one")
        from service.cli.calibrate_inputs import count_hint, source_frames

        sides.append(
            _detect_frames(
                source_frames(src, topic=tp, sampling=sampling),
                spec,
                inverted,
                f"detecting board ({side})",
                count_hint(src, sampling),
            )
        )
    left, right = sides
    lt = [s.timestamp_s for s in left]
    rt = [s.timestamp_s for s in right]
    if all(t is None for t in lt + rt):
        if len(left) != len(right):
            fail(
                f"the left stream has {len(left)} images and the right {len(right)}: image lists "
                "are paired in order, so they must be as long (or use --pairs)"
            )
        return list(zip(left, right, strict=True))
    if any(t is None for t in lt + rt):
        fail("one stream has timestamps and the other not: pair image lists with --pairs")
    skew = max_skew_s
    if skew is None:
        with _bad_input():
            skew = default_max_skew_s(lt)  # type: ignore[arg-type]
    idx = match_by_time(lt, rt, skew)  # type: ignore[arg-type]
    n_un = len(left) - len(idx)
    if n_un:
        typer.echo(
            f"{n_un} of {len(left)} left frames have no right frame within {skew:.4f} s", err=True
        )
    return [(left[i], right[j]) for i, j in idx]


@app.command("stereo")
def stereo(
    inputs: list[str] | None = typer.Argument(
        None,
        help="Instead of --pairs: two streams, left then right (videos, bags, directories, "
        "quoted globs), or one bag with two --topic; paired by timestamp.",
        metavar="INPUTS",
    ),
    board: Path = typer.Option(..., "--board", help="BOARD.yaml: the rig config's board keys."),
    left: Path = typer.Option(..., "--left", help="Left camera CAM file, any format."),
    right: Path = typer.Option(..., "--right", help="Right camera CAM file, any format."),
    pairs: Path | None = typer.Option(
        None, "--pairs", help="PAIRS.yaml: [{left: path, right: path}, ...]."
    ),
    out: Path = typer.Option(..., "--out", help="Where to write the result."),
    topic: list[str] = typer.Option([], "--topic", help="Image topic; one per camera."),
    every: int = typer.Option(1, "--every", help=_EVERY_HELP),
    fps: float | None = typer.Option(None, "--fps", help=_FPS_HELP),
    max_skew_s: float | None = typer.Option(
        None,
        "--max-skew-s",
        help="Largest left-right time difference of a pair (default half "
        "the left stream's frame period).",
    ),
    min_corner_fraction: float = typer.Option(0.5, "--min-corner-fraction", help=_FRACTION_HELP),
    inverted: bool = typer.Option(False, "--inverted", help=_INVERTED_HELP),
) -> None:
    """Stereo extrinsics T_left_right with fixed intrinsics, and the square-length check."""
    import yaml

    from service.calibration.stereo import stereo_calibrate
    from service.cli.calibrate_inputs import Frame, read_image_file

    _check_fraction(min_corner_fraction)
    if max_skew_s is not None and not max_skew_s > 0:
        fail(f"--max-skew-s must be above 0, got {max_skew_s:g}")
    if (pairs is None) == (not inputs):
        fail("give either --pairs PAIRS.yaml or the two streams as INPUTS")
    sampling = _sampling(every, fps)
    spec = _board(board)
    lcal, rcal = _camera_file(left), _camera_file(right)
    if pairs is not None:
        if topic:
            fail("--topic is for bags given as INPUTS, not for --pairs")
        doc = _yaml(pairs, "pairs file")
        if not isinstance(doc, list) or not doc:
            fail(f"pairs file {pairs} must be a list of {{left: path, right: path}}")
        paths: list[Path] = []
        for k, e in enumerate(doc):
            if not isinstance(e, dict) or "left" not in e or "right" not in e:
                fail(f"pairs file {pairs}: entry {k} needs left and right")
            paths += [pairs.parent / str(e["left"]), pairs.parent / str(e["right"])]

        def files() -> Iterator[Frame]:  # read one at a time: only detections are kept
            for p in paths:
                yield Frame(name=p.name, image=read_image_file(p), timestamp_s=None, path=p)

        seen = _detect_frames(files(), spec, inverted, "reading and detecting", len(paths))
        matched = [(seen[2 * i], seen[2 * i + 1]) for i in range(len(paths) // 2)]
    else:
        assert inputs is not None
        matched = _stereo_streams(inputs, topic, spec, sampling, inverted, max_skew_s)
    used: list[tuple[Any, Any]] = []
    for a, b in matched:
        why = _drop_reason(a, spec, min_corner_fraction, inverted)
        if why is None:
            why = _drop_reason(b, spec, min_corner_fraction, inverted)
            who = b.name
        else:
            who = a.name
        if why is None:
            for s, cam in ((a, lcal.intrinsics), (b, rcal.intrinsics)):
                if s.det.image_size != (cam.width, cam.height):
                    why = (
                        f"image is {s.det.image_size[0]}x{s.det.image_size[1]} but the camera "
                        f"file is for {cam.width}x{cam.height}"
                    )
                    who = s.name
        if why is not None:
            typer.echo(f"dropped pair {a.name} / {b.name}: {who}: {why}", err=True)
            continue
        used.append((a.det, b.det))
    _fail_if_inverted([s for ab in matched for s in ab], len(used), inverted)
    with _bad_input():
        result = stereo_calibrate(lcal.intrinsics, rcal.intrinsics, used, spec)
    doc_out = {"left": lcal.camera_id, "right": rcal.camera_id, **_plain(result.to_json())}
    write_atomic(out, yaml.safe_dump(doc_out, sort_keys=False, default_flow_style=None, width=100))
    sq = result.square
    typer.echo(
        f"T_left_right baseline {result.baseline_m * 1000:.2f} mm "
        f"+- {result.sigma_translation_mm:.3f} mm, +- {result.sigma_rotation_deg:.4f} deg "
        f"(1 sigma), rms {result.rms_px:.3f} px "
        f"from {result.n_pairs} pairs; square {sq.measured_m * 1000:.3f} mm vs "
        f"{sq.expected_m * 1000:.3f} mm ({sq.diagnosis})"
    )
    _echo_warnings(doc_out)
    if not sq.passed:
        raise typer.Exit(EXIT_QUALITY)
