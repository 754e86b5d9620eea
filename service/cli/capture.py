"""``calwatch capture``: a capture worker for any source OpenCV's VideoCapture opens.

Frames go to ``POST /v1/rigs/{rig}/frames`` through :class:`service.client.CalwatchClient`,
stamped in robot time: ``robot_time = camera_time + clock_offset_s`` (a camera's
``time_offset_s``). The camera time of a file is ``--start`` (default: when the command started)
plus the frame's position in the file; of a device or stream it is the host clock when the
frame was grabbed. ``--fps`` keeps at most that many frames per second of camera time (the
daemon samples again at the rig's ``sample_hz``); a file is read as fast as the daemon takes it
unless ``--realtime``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer

from service.cli._common import EXIT_BAD_INPUT, fail

#: Frame errors that drop one frame (counted ``rejected``) instead of stopping the worker.
_FRAME_ERRORS = ("InvalidImage", "UnsupportedMediaType", "PayloadTooLarge", "BadInput")


@dataclass(slots=True)
class CaptureCounts:
    """What a capture sent: frames per outcome."""

    read: int = 0
    skipped: int = 0  # beyond --fps
    queued: int = 0
    sampled_out: int = 0
    rejected: int = 0

    @property
    def sent(self) -> int:
        return self.queued + self.sampled_out + self.rejected


def open_source(source: str) -> tuple[Any, bool]:
    """A VideoCapture for ``0`` (a device index), a file path or a stream URL; (cap, is_file)."""
    import cv2

    if source.isdigit():
        cap = cv2.VideoCapture(int(source))
        is_file = False
    else:
        is_url = "://" in source
        if not is_url and not Path(source).is_file():
            fail(f"--source {source}: no such file (give a device index, a file or a URL)")
        cap = cv2.VideoCapture(source)
        is_file = not is_url
    if not cap.isOpened():
        fail(f"--source {source}: OpenCV cannot open it (is the device free, the codec known?)")
    return cap, is_file


class VideoCaptureWorker:
    """Reads ``cap`` and posts its frames; ``post(t_robot_s, jpeg_bytes) -> status``."""

    def __init__(
        self,
        cap: Any,
        post: Callable[[float, bytes], str],
        *,
        is_file: bool,
        start_s: float,
        clock_offset_s: float = 0.0,
        fps: float | None = None,
        realtime: bool = False,
        encoding: str = "jpg",
        clock: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if fps is not None and fps <= 0:
            raise ValueError("fps must be positive")
        self.cap = cap
        self.post = post
        self.is_file = is_file
        self.start_s = start_s
        self.clock_offset_s = clock_offset_s
        self.period_s = 1.0 / fps if fps else 0.0
        self.realtime = realtime
        self.ext = ".jpg" if encoding == "jpg" else ".png"
        self.clock = clock
        self.sleep = sleep
        self.counts = CaptureCounts()
        self._last_sent: float | None = None
        self._t0_wall = clock()

    def camera_time(self) -> float:
        """The camera time (s) of the frame just read."""
        import cv2

        if self.is_file:
            return self.start_s + float(self.cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
        return self.clock()

    def step(self) -> bool:
        """Read, and maybe send, one frame; False at the end of the source."""
        import cv2

        ok, image = self.cap.read()
        if not ok or image is None:
            return False
        self.counts.read += 1
        t_cam = self.camera_time()
        if self._last_sent is not None and t_cam < self._last_sent + 0.9 * self.period_s:
            self.counts.skipped += 1
            return True
        if self.realtime and self.is_file:
            wait_s = (t_cam - self.start_s) - (self.clock() - self._t0_wall)
            if wait_s > 0:
                self.sleep(wait_s)
        ok, buf = cv2.imencode(self.ext, image)
        if not ok:
            self.counts.rejected += 1
            return True
        status = self.post(t_cam + self.clock_offset_s, buf.tobytes())
        self._last_sent = t_cam
        if status == "queued":
            self.counts.queued += 1
        elif status == "sampled_out":
            self.counts.sampled_out += 1
        else:
            self.counts.rejected += 1
        return True


def capture(
    url: str = typer.Option("http://127.0.0.1:8000", "--url", help="The daemon's base URL."),
    rig: str = typer.Option(..., "--rig", help="Rig id."),
    camera: str = typer.Option(..., "--camera", help="Camera id (as in the rig's config)."),
    source: str = typer.Option(..., "--source", help="Device index (0), video file, or URL."),
    fps: float | None = typer.Option(None, "--fps", min=0.001, help="Send at most F frames/s."),
    clock_offset_s: float = typer.Option(
        0.0, "--clock-offset", help="Seconds added to camera time to get robot time."
    ),
    start_s: float | None = typer.Option(
        None, "--start", help="Camera time (s) of a file's first frame (default: now)."
    ),
    episode: str | None = typer.Option(None, "--episode", help="Episode id the frames belong to."),
    max_frames: int | None = typer.Option(None, "--max-frames", min=1, help="Stop after N read."),
    realtime: bool = typer.Option(False, "--realtime", help="Pace a file at its own frame rate."),
    encoding: str = typer.Option("jpg", "--encoding", help="jpg or png."),
) -> None:
    """Push the frames of a camera, file or stream to Calwatch (token from CALWATCH_TOKEN)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from service.client import CalwatchClient
    from service.errors import CalwatchError

    if encoding not in ("jpg", "png"):
        fail(f"--encoding {encoding}: use jpg or png")
    token = os.environ.get("CALWATCH_TOKEN")
    if not token:
        fail(
            "set CALWATCH_TOKEN to a token with the ingest role (calwatch token new --role ingest)"
        )
    cap, is_file = open_source(source)
    import cv2

    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if is_file else 0
    console = Console(stderr=True)
    with CalwatchClient(url, token, queue_full_retries=20) as cw:

        def post(t_s: float, data: bytes) -> str:
            try:
                return cw.post_frame(rig, camera, t_s, data, episode_id=episode).status
            except CalwatchError as e:
                if type(e).__name__ in _FRAME_ERRORS:
                    console.print(f"[yellow]frame at {t_s:.3f} rejected:[/] {e.message}")
                    return "rejected"
                raise

        worker = VideoCaptureWorker(
            cap,
            post,
            is_file=is_file,
            start_s=time.time() if start_s is None else start_s,
            clock_offset_s=clock_offset_s,
            fps=fps,
            realtime=realtime,
            encoding=encoding,
        )
        columns = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn()]
        columns.append(TextColumn("{task.fields[counts]}"))
        try:
            with Progress(*columns, console=console, transient=False) as progress:
                task = progress.add_task(
                    f"{rig}/{camera}", total=total or max_frames or None, counts=""
                )
                while max_frames is None or worker.counts.read < max_frames:
                    if not worker.step():
                        break
                    c = worker.counts
                    progress.update(
                        task,
                        completed=c.read,
                        counts=f"queued {c.queued} · sampled out {c.sampled_out} · "
                        f"rejected {c.rejected}",
                    )
        except KeyboardInterrupt:
            console.print("stopped")
        except CalwatchError as e:
            fail(e.message, EXIT_BAD_INPUT)
        finally:
            cap.release()
    c = worker.counts
    print(
        f"{rig}/{camera}: read {c.read} frames, sent {c.sent} (queued {c.queued}, "
        f"sampled out {c.sampled_out}, rejected {c.rejected}), skipped {c.skipped} beyond --fps"
    )
