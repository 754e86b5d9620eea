"""What ``calwatch calibrate`` reads: images, globs, directories, videos, ROS bags, MCAP; poses.

A source is one command-line argument: an image file, a directory of images (sorted by name), a
glob (quoted, so the shell leaves it: ``'caps/*.png'``), a video file (read with
``cv2.VideoCapture``; ``every`` or ``fps`` thin it, and ``every`` an image list too), a ROS 1 ``.bag``, a ROS 2 bag (its directory,
or its ``.db3``/``.mcap`` file) or a bare MCAP file (read with ``rosbags``; ``sensor_msgs/Image``
and ``sensor_msgs/CompressedImage``, one topic per source). Every frame carries a name (the file
name; ``video.mp4#120`` for frame 120; ``/topic@<stamp>`` for a bag message) and its time in
seconds when the source has one (video position; the message header's stamp, or the time it was
recorded when the stamp is zero).

Frames are read lazily, one at a time, so a long video is never held in memory.

POSES files (hand-eye): YAML ``[{image: path, T_base_ee: pose}, ...]`` with either pose form of
API.md, or CSV with a header row: ``image,`` then 16 row-major numbers, or
``image,x,y,z,qx,qy,qz,qw``. ``image`` is a path relative to the POSES file, or the name of a
frame of the given sources (``video.mp4#120``); a ``timestamp`` column/key instead matches the
frame of the sources nearest in time.
"""

from __future__ import annotations

import csv
import glob as globlib
import io
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from service.errors import BadInput

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    Array = NDArray[np.float64]

IMAGE_SUFFIXES = frozenset(
    {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".pnm", ".webp", ".jp2"}
)
VIDEO_SUFFIXES = frozenset(
    {".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv", ".ogv", ".mjpeg"}
)
BAG_SUFFIXES = frozenset({".bag", ".mcap", ".db3"})
IMAGE_MSGTYPES = frozenset({"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"})

SourceKind = Literal["images", "video", "bag"]


class BadCalibrationInput(BadInput):
    """A calibration input that cannot be read as given (says which and what to fix)."""

    code = "bad_calibration_input"


@dataclass(frozen=True, slots=True, kw_only=True)
class Source:
    """One command-line input: ``files`` for kind images, ``path`` for a video or a bag."""

    kind: SourceKind
    path: Path
    files: tuple[Path, ...] = ()
    label: str = ""


@dataclass(frozen=True, slots=True, kw_only=True)
class Frame:
    """One image of a source: gray uint8 (H, W), its name, its time in seconds if known."""

    name: str
    image: NDArray[np.uint8] = field(repr=False)
    timestamp_s: float | None
    path: Path | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class Sampling:
    """Which frames of a video or bag are read: every ``every``-th, or ``fps`` per second."""

    every: int = 1
    fps: float | None = None

    def __post_init__(self) -> None:
        if self.every < 1:
            raise BadCalibrationInput(f"--every must be 1 or more, got {self.every}")
        if self.fps is not None and not self.fps > 0:
            raise BadCalibrationInput(f"--fps must be above 0, got {self.fps}")
        if self.fps is not None and self.every != 1:
            raise BadCalibrationInput("give --every or --fps, not both")


def _has_glob(s: str) -> bool:
    return any(c in s for c in "*?[")


def _classify(p: Path) -> SourceKind:
    if p.is_dir():
        return "bag" if (p / "metadata.yaml").is_file() else "images"
    suf = p.suffix.lower()
    if suf in BAG_SUFFIXES:
        return "bag"
    if suf in VIDEO_SUFFIXES:
        return "video"
    return "images"


def _dir_images(d: Path) -> tuple[Path, ...]:
    files = tuple(
        sorted(f for f in d.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
    )
    if not files:
        raise BadCalibrationInput(
            f"directory {d} holds no image file ({', '.join(sorted(IMAGE_SUFFIXES))}); "
            "give videos and bags as files"
        )
    return files


def resolve_sources(args: Sequence[str | Path]) -> list[Source]:
    """One Source per argument (a glob of images is one source); BadCalibrationInput when an
    argument names nothing readable."""
    out: list[Source] = []
    for a in args:
        s = str(a)
        p = Path(s)
        if p.exists():
            kind = _classify(p)
            if kind == "images":
                files = _dir_images(p) if p.is_dir() else (p,)
                out.append(Source(kind="images", path=p, files=files, label=s))
            else:
                out.append(Source(kind=kind, path=p, label=s))
            continue
        if not _has_glob(s):
            raise BadCalibrationInput(f"input {s} does not exist")
        matches = sorted(Path(m) for m in globlib.glob(s) if Path(m).is_file())
        if not matches:
            raise BadCalibrationInput(f"no file matches {s}")
        kinds = {_classify(m) for m in matches}
        if kinds == {"images"}:
            out.append(Source(kind="images", path=p, files=tuple(matches), label=s))
        else:
            out.extend(Source(kind=_classify(m), path=m, label=str(m)) for m in matches)
    if not out:
        raise BadCalibrationInput("no input given: pass image files, directories, videos or bags")
    return out


def read_image_file(path: Path) -> NDArray[np.uint8]:
    """The gray image of an image file; BadInput (InvalidImage) if it is not one."""
    from service.vision.charuco import decode_image

    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise BadCalibrationInput(f"image {path} does not exist") from None
    except OSError as e:
        raise BadCalibrationInput(f"cannot read image {path}: {e}") from None
    return decode_image(data, name=str(path))


def _video_frames(path: Path, sampling: Sampling) -> Iterator[Frame]:
    import cv2

    from service.vision.charuco import to_gray

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise BadCalibrationInput(f"video {path} cannot be opened (not a video OpenCV can read)")
    try:
        rate = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        if sampling.fps is not None and rate <= 0:
            raise BadCalibrationInput(
                f"video {path} gives no frame rate; use --every N instead of --fps"
            )
        next_t = 0.0
        i = -1
        any_read = False
        while True:
            ok = cap.grab()
            if not ok:
                break
            i += 1
            any_read = True
            t = i / rate if rate > 0 else None
            if sampling.fps is not None:
                assert t is not None
                if t + 1e-9 < next_t:
                    continue
                next_t += 1.0 / sampling.fps
                while next_t <= t:  # a source slower than the requested rate
                    next_t += 1.0 / sampling.fps
            elif i % sampling.every:
                continue
            ok, img = cap.retrieve()
            if not ok or img is None:
                continue
            yield Frame(name=f"{path.name}#{i}", image=to_gray(img), timestamp_s=t, path=path)
        if not any_read:
            raise BadCalibrationInput(f"video {path} holds no frame OpenCV can decode")
    finally:
        cap.release()


_BAYER = {"rggb": "BG", "bggr": "RG", "gbrg": "GR", "grbg": "GB"}  # ROS name -> OpenCV's


def image_from_msg(msg: Any, msgtype: str, where: str) -> NDArray[np.uint8]:
    """Gray uint8 image of a deserialized sensor_msgs Image or CompressedImage."""
    import cv2
    import numpy as np

    from service.vision.charuco import decode_image, to_gray

    if msgtype.endswith("CompressedImage"):
        return decode_image(bytes(np.asarray(msg.data, dtype=np.uint8)), name=where)
    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    raw = np.asarray(msg.data, dtype=np.uint8)
    channels = {
        "mono8": 1,
        "8uc1": 1,
        "bgr8": 3,
        "rgb8": 3,
        "8uc3": 3,
        "bgra8": 4,
        "rgba8": 4,
        "8uc4": 4,
        "mono16": 1,
        "16uc1": 1,
    }
    bayer = enc.startswith("bayer_") and enc.endswith("8") and enc[6:10] in _BAYER
    if enc not in channels and not bayer:
        raise BadCalibrationInput(
            f"{where}: image encoding {msg.encoding!r} is not supported (mono8/16, bgr8, rgb8, "
            "bgra8, rgba8, bayer_*8, or a CompressedImage)"
        )
    depth = 2 if enc in ("mono16", "16uc1") else 1
    ch = 1 if bayer else channels[enc]
    if h <= 0 or w <= 0 or step < w * ch * depth or raw.size < step * h:
        raise BadCalibrationInput(
            f"{where}: image of {w}x{h} with step {step} does not fit its {raw.size} bytes"
        )
    rows = raw[: step * h].reshape(h, step)[:, : w * ch * depth]
    if depth == 2:
        dt = ">u2" if int(getattr(msg, "is_bigendian", 0)) else "<u2"
        img16 = np.ascontiguousarray(rows).view(dt).reshape(h, w).astype(np.uint16)
        return to_gray(img16)
    img = np.ascontiguousarray(rows).reshape(h, w, ch) if ch > 1 else rows.reshape(h, w)
    if bayer:
        code = getattr(cv2, f"COLOR_Bayer{_BAYER[enc[6:10]]}2GRAY")
        return to_gray(cv2.cvtColor(np.ascontiguousarray(img), code))
    if enc.startswith("rgb"):
        img = img[:, :, [2, 1, 0, 3][:ch]]
    return to_gray(np.ascontiguousarray(img))


def bag_image_topics(path: Path) -> dict[str, str]:
    """topic -> message type of every image topic in the bag or MCAP file ``path``."""
    reader = _open_bag(path)
    with reader:
        return {c.topic: c.msgtype for c in reader.connections if c.msgtype in IMAGE_MSGTYPES}


def _open_bag(path: Path) -> Any:
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:  # pragma: no cover - a dependency of the package
        raise BadCalibrationInput("reading bags needs the rosbags package") from None
    from rosbags.typesys import Stores, get_typestore

    try:
        return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    except Exception as e:  # rosbags raises its own error classes for every malformed bag
        raise BadCalibrationInput(f"bag {path} cannot be read: {e}") from None


def _bag_frames(path: Path, topic: str | None, sampling: Sampling) -> Iterator[Frame]:
    reader = _open_bag(path)
    try:
        reader.open()
    except Exception as e:
        raise BadCalibrationInput(f"bag {path} cannot be read: {e}") from None
    try:
        images = {c.topic: c for c in reader.connections if c.msgtype in IMAGE_MSGTYPES}
        if not images:
            raise BadCalibrationInput(
                f"bag {path} has no sensor_msgs/Image or CompressedImage topic"
            )
        if topic is None:
            if len(images) > 1:
                raise BadCalibrationInput(
                    f"bag {path} has {len(images)} image topics ({', '.join(sorted(images))}): "
                    "choose one with --topic"
                )
            topic = next(iter(images))
        if topic not in images:
            raise BadCalibrationInput(
                f"bag {path} has no image topic {topic} (image topics: {', '.join(sorted(images))})"
            )
        conns = [c for c in reader.connections if c.topic == topic and c.msgtype in IMAGE_MSGTYPES]
        next_t: float | None = None
        for k, (conn, t_ns, raw) in enumerate(reader.messages(connections=conns)):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as e:
                raise BadCalibrationInput(f"bag {path}: message {k} on {topic}: {e}") from None
            stamp = msg.header.stamp
            t = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
            if t == 0.0:
                t = 1e-9 * float(t_ns)
            if sampling.fps is not None:
                if next_t is not None and t + 1e-9 < next_t:
                    continue
                next_t = t + 1.0 / sampling.fps
            elif k % sampling.every:
                continue
            name = f"{topic}@{t:.6f}"
            yield Frame(
                name=name, image=image_from_msg(msg, conn.msgtype, name), timestamp_s=t, path=path
            )
    finally:
        reader.close()


def source_frames(
    src: Source, *, topic: str | None = None, sampling: Sampling | None = None
) -> Iterator[Frame]:
    """Frames of one source, read one at a time."""
    sampling = sampling or Sampling()
    if src.kind == "images":
        if topic is not None:
            raise BadCalibrationInput(f"--topic is for bags and MCAP files; {src.label} is neither")
        if sampling.fps is not None:
            raise BadCalibrationInput(
                f"--fps is for videos and bags; {src.label} is images (use --every N)"
            )
        for f in src.files[:: sampling.every]:
            yield Frame(name=f.name, image=read_image_file(f), timestamp_s=None, path=f)
    elif src.kind == "video":
        if topic is not None:
            raise BadCalibrationInput(f"--topic is for bags and MCAP files; {src.label} is a video")
        yield from _video_frames(src.path, sampling)
    else:
        yield from _bag_frames(src.path, topic, sampling)


def count_hint(src: Source, sampling: Sampling | None = None) -> int | None:
    """How many frames an image source gives (None for a video or a bag: not known unread)."""
    every = sampling.every if sampling is not None else 1
    return len(src.files[::every]) if src.kind == "images" else None


# --- stereo pairing -----------------------------------------------------------------------------


def default_max_skew_s(times: Sequence[float]) -> float:
    """Half the median frame period of a stream (its times in seconds, ascending)."""
    import numpy as np

    t = np.sort(np.asarray(times, dtype=np.float64))
    if t.size < 2:
        raise BadCalibrationInput(
            "a stream with fewer than 2 frames gives no frame period: set --max-skew-s"
        )
    d = np.diff(t)
    d = d[d > 0]
    if d.size == 0:
        raise BadCalibrationInput("every frame of the stream has the same time: set --max-skew-s")
    return float(0.5 * np.median(d))


def match_by_time(
    left: Sequence[float], right: Sequence[float], max_skew_s: float
) -> list[tuple[int, int]]:
    """Index pairs (i, j) of left and right frames whose times differ by at most ``max_skew_s``.

    Each frame is used at most once: the closest pairs first (mutual nearest neighbours win).
    Pairs come back in left order.
    """
    import numpy as np

    lt = np.asarray(left, dtype=np.float64)
    rt = np.asarray(right, dtype=np.float64)
    if lt.size == 0 or rt.size == 0:
        return []
    order = np.argsort(rt, kind="stable")
    rs = rt[order]
    cand: list[tuple[float, int, int]] = []
    for i, t in enumerate(lt):
        k = int(np.searchsorted(rs, t))
        for kk in (k - 1, k):
            if 0 <= kk < rs.size and abs(rs[kk] - t) <= max_skew_s:
                cand.append((abs(float(rs[kk] - t)), i, int(order[kk])))
    cand.sort()
    used_l: set[int] = set()
    used_r: set[int] = set()
    out: list[tuple[int, int]] = []
    for _, i, j in cand:
        if i in used_l or j in used_r:
            continue
        used_l.add(i)
        used_r.add(j)
        out.append((i, j))
    return sorted(out)


# --- POSES ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class PoseEntry:
    """One row of POSES: the image (path relative to the POSES file, or a frame name) or a
    time, and T_base_ee (4, 4)."""

    row: int
    image: str | None
    timestamp_s: float | None
    T_base_ee: Array = field(repr=False)


def _pose_of(node: object, where: str) -> Array:
    from service.robots.poses import parse_pose

    return parse_pose(node, where=where)


def _float(v: str, where: str) -> float:
    try:
        return float(v)
    except ValueError:
        raise BadCalibrationInput(f"{where}: {v!r} is not a number") from None


def _csv_poses(text: str, path: Path) -> list[PoseEntry]:
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if len(rows) < 2:
        raise BadCalibrationInput(f"poses file {path} needs a header row and at least one pose row")
    head = [h.strip().lower() for h in rows[0]]
    key = head[0] if head else ""
    if key not in ("image", "timestamp"):
        raise BadCalibrationInput(
            f"poses file {path}: the header's first column must be image (or timestamp), "
            f"got {rows[0][0]!r}"
        )
    n = len(head) - 1
    quat = head[1:] == ["x", "y", "z", "qx", "qy", "qz", "qw"]
    if not quat and n != 16:
        raise BadCalibrationInput(
            f"poses file {path}: after {key}, the header must name 16 row-major matrix entries "
            f"or x,y,z,qx,qy,qz,qw; it has {n} columns ({','.join(rows[0][1:])})"
        )
    out: list[PoseEntry] = []
    for k, r in enumerate(rows[1:], start=2):
        where = f"poses file {path}, line {k}"
        if len(r) != len(head):
            raise BadCalibrationInput(f"{where}: {len(r)} columns, the header has {len(head)}")
        vals = [_float(v.strip(), where) for v in r[1:]]
        node: dict[str, Any] = (
            {"translation": vals[:3], "quaternion_xyzw": vals[3:]}
            if quat
            else {"matrix": [vals[4 * i : 4 * i + 4] for i in range(4)]}
        )
        first = r[0].strip()
        out.append(
            PoseEntry(
                row=k,
                image=first if key == "image" else None,
                timestamp_s=_float(first, where) if key == "timestamp" else None,
                T_base_ee=_pose_of(node, f"{where}: T_base_ee"),
            )
        )
    return out


def _yaml_poses(doc: Any, path: Path) -> list[PoseEntry]:
    if isinstance(doc, dict) and "poses" in doc:
        doc = doc["poses"]
    if not isinstance(doc, list) or not doc:
        raise BadCalibrationInput(
            f"poses file {path} must be a list of {{image: path, T_base_ee: pose}}"
        )
    out: list[PoseEntry] = []
    for k, e in enumerate(doc):
        where = f"poses file {path}: entry {k}"
        if (
            not isinstance(e, dict)
            or "T_base_ee" not in e
            or not ("image" in e or "timestamp" in e)
        ):
            raise BadCalibrationInput(f"{where} needs image (or timestamp) and T_base_ee")
        ts = e.get("timestamp")
        if ts is not None and (isinstance(ts, bool) or not isinstance(ts, (int, float))):
            raise BadCalibrationInput(f"{where}: timestamp must be a number of seconds")
        out.append(
            PoseEntry(
                row=k,
                image=str(e["image"]) if "image" in e else None,
                timestamp_s=float(ts) if ts is not None else None,
                T_base_ee=_pose_of(e["T_base_ee"], f"{where}: T_base_ee"),
            )
        )
    return out


def read_poses(path: Path) -> list[PoseEntry]:
    """POSES.yaml or POSES.csv (recognised from the content: a first line starting with
    ``image,`` or ``timestamp,`` is CSV)."""
    import yaml

    try:
        text = path.read_text()
    except FileNotFoundError:
        raise BadCalibrationInput(f"poses file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise BadCalibrationInput(f"cannot read poses file {path}: {e}") from None
    text = text.removeprefix("\ufeff")  # a spreadsheet's byte-order mark
    first = text.lstrip().split("\n", 1)[0].strip().lower().replace(" ", "")
    if first.startswith(("image,", "timestamp,")):
        return _csv_poses(text, path)
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        msg = str(e).splitlines()[0] if str(e) else "parse error"
        raise BadCalibrationInput(f"poses file {path} is not valid YAML or CSV: {msg}") from None
    return _yaml_poses(doc, path)
