"""Flows 1 and 2 of ARCHITECTURE.md: frames in, spooled, queued, detected, stored compactly.

:meth:`Pipeline.accept` is what ``POST /v1/rigs/{rig}/frames`` calls (in a worker thread of the
server): validate, offer the frame to a collecting recalibration, sample by timestamp, check
the file is whole (PNG chunk CRCs, JPEG end marker; decoding is the worker's), reserve a queue slot (429 when none is free), write the image to the spool (fsync) and its row,
and only then answer ``queued``; concurrent frames share one directory fsync and one commit
(:class:`_GroupCommit`). A pool of detection threads (OpenCV and libapriltag release the
GIL) takes queued frames, detects the fixed tags through the pinned calibration (inside the
regions where the references put them, for fixed cameras), stores the detections and, for an
ended episode whose last frame this was, lets :class:`~service.daemon.analysis.EpisodeAnalyzer`
run. At start every frame still ``queued`` in the database is queued again.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.exc import IntegrityError

from service.calibration.model import CameraCalibration, TagReference
from service.config import CameraConfig, RigConfig, Settings
from service.daemon.analysis import EpisodeAnalyzer, tag_json
from service.daemon.images import check_integrity, decode_gray, image_header
from service.daemon.metrics import DETECTION_SECONDS
from service.daemon.tag_detection import detect_frame_tags, detection_settings
from service.errors import (
    BadInput,
    CalwatchError,
    EpisodeClosed,
    InsufficientStorage,
    NotFound,
    QueueFull,
    Unavailable,
)
from service.monitoring.led import LedRegion, led_intensity
from service.storage import Database
from service.storage.repos.frames import EpisodeRef, FrameIndex
from service.storage.spool import Spool
from service.vision.apriltag import DetectionSettings, DetectorConfig, TagDetection

log = logging.getLogger("calwatch.pipeline")

Gray = NDArray[np.uint8]
#: Images (encoded bytes, or the gray image a recalibration already decoded) kept in memory for
#: the first this many queued frames; the rest are re-read from the spool, so that a full queue
#: of 720p frames does not hold gigabytes.
IN_MEMORY_FRAMES = 64
#: Seconds a detection thread waits before retrying a frame while the database is away.
UNAVAILABLE_RETRY_S = 1.0
#: A robot state this close in time places the ee tag (and a wrist camera's tags) for the
#: predicted-region search.
FK_MATCH_S = 0.05
REQUEUE_RETRY_S = 5.0
#: Episodes remembered as closed (ended), the oldest forgotten first; an ended episode never
#: records again, so what this holds stays true.
CLOSED_EPISODES_KEPT = 4096


class FrameCollectors(Protocol):
    """A recalibration's frame intake (``service.recalibration.collector.FrameCollectors``)."""

    def wants(self, rig_id: str, camera_id: str, timestamp_s: float) -> bool: ...

    def offer(self, rig_id: str, camera_id: str, timestamp_s: float, image_gray: Gray) -> None: ...


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameMeta:
    """The ``meta`` part of a frame upload, validated."""

    camera_id: str
    timestamp: float
    episode_id: str | None = None
    frame_id: str | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameAck:
    frame_id: str
    status: str  # queued | sampled_out


class _Sampler:
    """Per (rig, camera): keep a frame when its timestamp is a period past the last kept one.

    Judged by timestamps, not arrival; a timestamp that goes back (a new recording, a clock
    reset) starts over. Frames are kept a tenth of a period early, absorbing capture jitter.
    """

    def __init__(self, last: dict[tuple[str, str], float]) -> None:
        self._last = dict(last)
        self._highest = dict(last)  # the latest timestamp ever kept (a reset lowers _last only)
        self._lock = threading.Lock()

    def merge(self, last: dict[tuple[str, str], float]) -> None:
        with self._lock:
            for k, t in last.items():
                self._last[k] = max(t, self._last.get(k, t))
                self._highest[k] = max(t, self._highest.get(k, t))

    def wants(self, key: tuple[str, str], t_s: float, hz: float) -> bool:
        with self._lock:
            last = self._last.get(key)
        period = 1.0 / hz
        return last is None or t_s < last - period or t_s - last >= 0.9 * period

    def not_after_highest(self, key: tuple[str, str], t_s: float) -> bool:
        """Whether ``t_s`` is not later than every timestamp kept so far (or none is known): a
        frame that was queued before has such a timestamp."""
        with self._lock:
            highest = self._highest.get(key)
        return highest is None or t_s <= highest

    def kept(self, key: tuple[str, str], t_s: float) -> None:
        with self._lock:
            last = self._last.get(key)
            if last is None or t_s > last or t_s < last - 1.0:
                self._last[key] = t_s
            self._highest[key] = max(t_s, self._highest.get(key, t_s))


class _ClosedEpisodes:
    """The (rig, episode id) of episodes known to have ended: a frame naming one is
    refused from this dict alone, before sampling, with no query. Filled when an episode ends
    in this process and when a frame's commit finds its episode ended (another daemon ended
    it, or it ended before a restart); that commit-time look-up is the one the row needed
    anyway, and is what refuses a frame the cache does not know about yet."""

    def __init__(self, kept: int = CLOSED_EPISODES_KEPT) -> None:
        self._ended: dict[tuple[str, str], None] = {}  # insertion-ordered: oldest first
        self._kept = kept
        self._lock = threading.Lock()

    def add(self, rig_id: str, episode_id: str) -> None:
        with self._lock:
            self._ended[(rig_id, episode_id)] = None
            while len(self._ended) > self._kept:
                del self._ended[next(iter(self._ended))]

    def check(self, rig_id: str, episode_id: str) -> None:
        """Raise :class:`EpisodeClosed` if the episode is known to have ended."""
        if (rig_id, episode_id) in self._ended:
            raise _closed(rig_id, episode_id)


def _closed(rig_id: str, episode_id: str) -> EpisodeClosed:
    return EpisodeClosed(
        f"episode {episode_id!r} of rig {rig_id!r} has ended (GET /v1/rigs/{rig_id}/episodes/"
        f"{episode_id} gives its status): a frame sent now would enter no verdict; send an "
        "episode's frames before ending it, and a later recording's under its own episode_id",
        details={"rig_id": rig_id, "episode_id": episode_id},
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class _Row:
    """An acknowledged-to-be frame's row; its file is written and renamed, its directory not
    fsynced yet."""

    rig_id: str
    camera_id: str
    frame_uid: str
    episode_id: str | None  # None: the episode recording at ``timestamp``, if any
    timestamp: float
    spool_path: str
    media_type: str


class _Pending:
    __slots__ = ("error", "pk", "row")

    def __init__(self, row: _Row) -> None:
        self.row = row
        self.pk: int | None = None
        self.error: BaseException | None = None


class _GroupCommit:
    """Group commit of frame rows: one directory fsync and one transaction per batch.

    Request threads write and fsync their files concurrently, then call :meth:`commit`. One of
    them at a time is the committer (leader): it takes every row waiting, fsyncs their
    directories once each (after every rename, before the commit), inserts the rows in one
    transaction (each row's episode looked up there, so a frame costs no session of its own;
    a row whose episode has ended is refused 409 ``episode_closed``) and commits once, then wakes the others, whose rows were in its batch or wait
    for the next leader. Each caller returns only once its row is committed, or raises its
    batch's error; a duplicate ``frame_uid`` (IntegrityError) makes the batch commit its rows
    one by one, so only the duplicate's caller sees it.
    """

    def __init__(self, db: Database, spool: Spool, closed: _ClosedEpisodes | None = None) -> None:
        self._db = db
        self._spool = spool
        self._closed = closed if closed is not None else _ClosedEpisodes()
        self._cv = threading.Condition()
        self._waiting: list[_Pending] = []
        self._leading = False

    def commit(self, row: _Row) -> int:
        me = _Pending(row)
        with self._cv:
            self._waiting.append(me)
            while me.pk is None and me.error is None:
                if self._leading:
                    self._cv.wait()
                    continue
                self._leading = True
                batch, self._waiting = self._waiting, []
                self._cv.release()
                try:
                    self._run(batch)
                finally:
                    self._cv.acquire()
                    self._leading = False
                    self._cv.notify_all()
        if me.error is not None:
            raise me.error
        assert me.pk is not None
        return me.pk

    def _run(self, batch: list[_Pending]) -> None:
        try:
            self._spool.sync_dirs([p.row.spool_path for p in batch])
            self._insert(batch)
        except IntegrityError:
            for p in batch:
                p.error = None  # the batch attempt's (an episode not found yet) is stale now
                try:
                    self._insert([p])
                except BaseException as e:  # handed to its caller
                    p.error = e
        except BaseException as e:  # handed to every caller of the batch
            for p in batch:
                p.error = e

    def _insert(self, batch: list[_Pending]) -> None:
        with self._db.connection(write=True) as conn:
            index = FrameIndex(conn)
            now = datetime.fromtimestamp(self._db.clock(), UTC)
            named: dict[tuple[str, str], EpisodeRef | None] = {}  # one lookup per episode id
            kept: list[_Pending] = []
            rows: list[dict[str, object]] = []
            for p in batch:
                r = p.row
                try:
                    if r.episode_id is not None:
                        key = (r.rig_id, r.episode_id)
                        if key not in named:
                            named[key] = _episode_of(index, r.rig_id, r.episode_id, r.timestamp)
                        episode = named[key]
                    else:
                        episode = _episode_of(index, r.rig_id, None, r.timestamp)
                except NotFound as e:
                    p.error = e
                    continue
                if episode is not None and episode.status != "recording":
                    # ended (analyzing) or analysed: the frame would enter no verdict
                    self._closed.add(r.rig_id, episode.episode_id)
                    p.error = _closed(r.rig_id, episode.episode_id)
                    continue
                kept.append(p)
                rows.append(
                    {
                        "rig_id": r.rig_id,
                        "camera_id": r.camera_id,
                        "frame_uid": r.frame_uid,
                        "episode_pk": episode.pk if episode else None,
                        "timestamp": r.timestamp,
                        "status": "queued",
                        "spool_path": r.spool_path,
                        "media_type": r.media_type,
                        "purpose": "monitor",
                        "received_at": now,
                    }
                )
            pks = index.add_many(rows)
        for p, pk in zip(kept, pks, strict=True):
            p.pk = pk


class Pipeline:
    """The ingest queue and its detection pool; :meth:`start` / :meth:`stop` run it."""

    def __init__(
        self,
        *,
        settings: Settings,
        db: Database,
        spool: Spool,
        analyzer: EpisodeAnalyzer,
        collectors: FrameCollectors | None = None,
        workers: int | None = None,
        detector: DetectorConfig | None = None,
    ) -> None:
        self.settings = settings
        self.db = db
        self.spool = spool
        self.analyzer = analyzer
        self.collectors = collectors
        self.capacity = settings.ingest.queue_size
        self.n_workers = workers or settings.ingest.workers or os.cpu_count() or 1
        # one detector config for every camera (tests), else each camera's from its config
        self.detector = detector
        self._settings: dict[tuple[str, str], DetectionSettings] = {}
        self._items: deque[tuple[int, Gray | bytes | None]] = deque()
        self._cv = threading.Condition()
        self._pending = 0  # queued or being detected
        self._busy = 0
        self._stopping = False
        self._threads: list[threading.Thread] = []
        self._rate_s = 0.05  # running mean of seconds per frame, for Retry-After
        self._sampler = _Sampler({})  # filled from the database at start
        self._closed = _ClosedEpisodes()
        self._commits = _GroupCommit(db, spool, self._closed)

    # -- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Re-queue spooled frames, sweep orphan files, start the detection threads.

        A database that cannot be read yet (not migrated, not answering) does not stop the
        start: the re-queue is retried every ``REQUEUE_RETRY_S`` until it succeeds.
        """
        self._stopping = False
        if not self._requeue():
            threading.Thread(
                target=self._requeue_later, name="calwatch-requeue", daemon=True
            ).start()
        for i in range(self.n_workers):
            t = threading.Thread(target=self._work, name=f"calwatch-detect-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        self.analyzer.start()

    def _requeue(self) -> bool:
        try:
            with self.db.read() as uow:
                queued = uow.frames.queued()
                paths = uow.frames.spool_paths()
                last = uow.frames.last_kept()
        except Exception as e:
            log.warning("spooled frames not re-queued yet (%s); retrying", type(e).__name__)
            return False
        self._sampler.merge(last)
        removed = self.spool.sweep(paths)
        if removed:
            log.info("spool: removed %d files no frame row references", removed)
        with self._cv:
            for pk in queued:
                self._items.append((pk, None))
            self._pending += len(queued)
            self._cv.notify_all()
        if queued:
            log.info("re-queued %d spooled frames acknowledged before the restart", len(queued))
        return True

    def _requeue_later(self) -> None:
        while not self._stopping:
            with self._cv:
                self._cv.wait(REQUEUE_RETRY_S)
            if self._stopping or self._requeue():
                return

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop taking frames off the queue; frames still queued stay spooled for next start."""
        with self._cv:
            self._stopping = True
            self._cv.notify_all()
        for t in self._threads:
            t.join(timeout_s)
        self._threads.clear()
        self.analyzer.stop()

    def drain(self, timeout_s: float = 60.0) -> bool:
        """Wait until every queued frame is processed and pending analyses ran (tests, demo)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self._pending > 0:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        self.analyzer.run_pending()
        return True

    @property
    def pending(self) -> int:
        return self._pending

    # -- ingest (the frames endpoint) ---------------------------------------------------------

    def episode_ended(self, episode_pk: int) -> None:
        """An episode ended (the end route): its frames are refused from now on, and its
        analysis runs once no frame of it is queued."""
        try:
            with self.db.read() as uow:
                ep = uow.frames.episode_by_pk(episode_pk)
        except Exception as e:  # the end is committed; a frame's commit still finds it ended
            log.warning("ended episode %d not cached (%s)", episode_pk, type(e).__name__)
            ep = None
        if ep is not None and ep.ended:
            self._closed.add(ep.rig_id, ep.episode_id)
        self.analyzer.notify(episode_pk)

    def meta(
        self, camera_id: str, timestamp: float, episode_id: str | None, frame_id: str | None
    ) -> FrameMeta:
        return FrameMeta(
            camera_id=camera_id, timestamp=timestamp, episode_id=episode_id, frame_id=frame_id
        )

    def accept(
        self, rig_id: str, meta: FrameMeta, data: bytes, *, screened: bool = False
    ) -> FrameAck:
        """Take one frame; raises the API's errors (404, 413, 415, 422, 429, 507).

        ``screened``: the caller already ran :func:`~service.daemon.images.screen_frame` on
        these bytes (the frames route does), so the structure check is not run a second time.
        """
        rig = self.settings.rig(rig_id)
        if rig is None:
            raise NotFound(
                f"no rig {rig_id!r}; GET /v1/rigs lists the configured rigs",
                details={"rig_id": rig_id},
            )
        cam = rig.camera(meta.camera_id)
        if cam is None:
            raise NotFound(
                f"rig {rig_id!r} has no camera {meta.camera_id!r}; "
                f"its cameras: {', '.join(c.id for c in rig.cameras)}",
                details={"rig_id": rig_id, "camera_id": meta.camera_id},
            )
        if not math.isfinite(meta.timestamp):
            raise BadInput(
                "meta.timestamp must be a finite number of seconds in robot time",
                details={"timestamp": str(meta.timestamp)},
            )
        head = image_header(data, max_side_px=self.settings.ingest.max_image_side_px)
        uid = meta.frame_id or uuid.uuid4().hex
        key = (rig_id, cam.id)
        # A resent frame (same frame_id) gets the answer its first copy got, before anything
        # else happens to it. Only a frame whose timestamp is not past every kept one can have
        # been queued, so a new frame in time order costs no query; two copies racing each
        # other are caught by the row's unique key in the commit below.
        if meta.frame_id is not None and self._sampler.not_after_highest(key, meta.timestamp):
            with self.db.connection(write=False) as conn:
                if FrameIndex(conn).uid_seen(rig_id, meta.frame_id):
                    return FrameAck(frame_id=uid, status="queued")
        if meta.episode_id is not None:  # one dict look-up: refused whether or not sampled
            self._closed.check(rig_id, meta.episode_id)
        collecting = self.collectors is not None and self.collectors.wants(
            rig_id, cam.id, meta.timestamp
        )
        sampled = self._sampler.wants(key, meta.timestamp, rig.monitoring.sample_hz)
        if not collecting and not sampled:
            return FrameAck(frame_id=uid, status="sampled_out")
        if not screened:
            check_integrity(data, head)  # a truncated JPEG would still decode
        gray: Gray | None = None
        if collecting:
            assert self.collectors is not None
            gray = decode_gray(data)
            self.collectors.offer(rig_id, cam.id, meta.timestamp, gray)
        if not sampled:
            return FrameAck(frame_id=uid, status="sampled_out")
        self._reserve()
        try:
            rel = self.spool.write_file(rig_id, cam.id, data, head.ext)
            try:
                pk = self._commits.commit(
                    _Row(
                        rig_id=rig_id,
                        camera_id=cam.id,
                        frame_uid=uid,
                        episode_id=meta.episode_id,
                        timestamp=meta.timestamp,
                        spool_path=rel,
                        media_type=head.media_type,
                    )
                )
            except IntegrityError as e:
                # a resent frame_id, or the same one twice at once: its first copy is queued
                self.spool.delete(rel)
                with self.db.connection(write=False) as conn:
                    if not FrameIndex(conn).uid_seen(rig_id, uid):
                        # another constraint: not a duplicate, never "queued"
                        log.error(
                            "the database refused frame %s of %s/%s: %s",
                            uid,
                            rig_id,
                            cam.id,
                            e.orig,
                        )
                        raise
                self._release()
                return FrameAck(frame_id=uid, status="queued")
            except BaseException:
                self.spool.delete(rel)
                raise
        except BaseException:
            self._release()
            raise
        self._sampler.kept(key, meta.timestamp)
        with self._cv:
            keep = gray if gray is not None else data
            self._items.append((pk, keep if len(self._items) < IN_MEMORY_FRAMES else None))
            self._cv.notify()
        return FrameAck(frame_id=uid, status="queued")

    def _reserve(self) -> None:
        with self._cv:
            if self._pending >= self.capacity:
                wait_s = max(1.0, self._pending * self._rate_s / self.n_workers)
                raise QueueFull(
                    f"the detection queue is full ({self._pending} frames); retry after "
                    f"{wait_s:.0f} s or send fewer frames per second",
                    retry_after_s=wait_s,
                )
            self._pending += 1

    def _release(self) -> None:
        with self._cv:
            self._pending -= 1
            self._cv.notify_all()

    # -- detection ----------------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            with self._cv:
                while not self._items and not self._stopping:
                    self._cv.wait()
                if self._stopping:
                    return
                pk, image = self._items.popleft()
                self._busy += 1
            t0 = time.perf_counter()
            retry = False
            try:
                episode_pk = self.process(pk, image)
            except (Unavailable, InsufficientStorage) as e:
                # the database is away or its disk is full: the frame stays queued (in memory
                # and in its row) and is tried again once it answers, not left until a restart
                log.warning("frame %d: %s; retrying", pk, e.message)
                retry = True
                episode_pk = None
            except Exception:
                log.exception("frame %d: detection failed", pk)
                episode_pk = None
            finally:
                dt = time.perf_counter() - t0
                with self._cv:
                    self._busy -= 1
                    if not retry:
                        self._rate_s = 0.9 * self._rate_s + 0.1 * dt
            if retry:
                with self._cv:
                    self._items.appendleft((pk, image))
                    self._cv.wait(UNAVAILABLE_RETRY_S)  # stop() notifies: no wait at shutdown
                continue
            self._release()
            if episode_pk is not None:
                self.analyzer.notify(episode_pk)

    def process(self, pk: int, image: Gray | bytes | None = None) -> int | None:
        """Detect one spooled frame and store its detections; returns its episode's key."""
        with self.db.read() as uow:
            frame = uow.frames.get(pk)
            if frame is None or frame.status != "queued":
                return None
            episode = uow.frames.episode_by_pk(frame.episode_pk) if frame.episode_pk else None
            version_id = (
                episode.calibration_version
                if episode is not None
                else (v.id if (v := uow.calibrations.active(frame.rig_id)) else None)
            )
            version = (
                uow.calibrations.get(frame.rig_id, version_id) if version_id is not None else None
            )
            refs = list(version.tag_references) if version else []  # with established ones
            rig = self.settings.rig(frame.rig_id)
            cam_cfg = rig.camera(frame.camera_id) if rig else None
            T_base_ee = uow.robot_states.nearest(frame.rig_id, frame.timestamp, FK_MATCH_S)
        error: str | None = None
        data: dict[str, Any] = {"tags": []}
        try:
            if isinstance(image, np.ndarray):
                gray = image
            else:
                if image is None:
                    if frame.spool_path is None:
                        raise BadInput("the frame's spooled image is gone")
                    image = self.spool.read(frame.spool_path)
                gray = decode_gray(image)
            cal = version.camera(frame.camera_id) if version else None
            if rig is None or cam_cfg is None:
                data["reason"] = "camera_not_configured"
            elif cal is None:
                data["reason"] = "camera_not_calibrated"
            else:
                t_detect = time.perf_counter()
                dets = self._detect(gray, rig, cal, refs, T_base_ee)
                DETECTION_SECONDS.labels(frame.rig_id, frame.camera_id).observe(
                    time.perf_counter() - t_detect
                )
                data["tags"] = [tag_json(d) for d in dets]
            if rig is not None and cam_cfg is not None:
                led = _led(gray, rig, cam_cfg)
                if led is not None:
                    data["led"] = led
        except (CalwatchError, OSError, ValueError) as e:
            error = f"{type(e).__name__}: {e}"
            log.warning("frame %d of %s/%s: %s", pk, frame.rig_id, frame.camera_id, error)
        # the image stays until its episode's verdict (kept for flagged episodes)
        drop = frame.episode_pk is None
        with self.db.write() as uow:
            if error is None:
                uow.detections.add(
                    frame_pk=pk,
                    rig_id=frame.rig_id,
                    camera_id=frame.camera_id,
                    episode_pk=frame.episode_pk,
                    timestamp=frame.timestamp,
                    data=data,
                    now=uow.now(),
                )
            uow.frames.finish(pk, now=uow.now(), error=error, drop_image=drop)
        if drop and frame.spool_path:
            self.spool.delete(frame.spool_path)
        return frame.episode_pk

    def _detect(
        self,
        gray: Gray,
        rig: RigConfig,
        cal: CameraCalibration,
        refs: list[TagReference],
        T_base_ee: NDArray[np.float64] | None,
    ) -> list[TagDetection]:
        settings: DetectionSettings | DetectorConfig | None = self.detector
        if settings is None:
            key = (rig.id, cal.camera_id)
            settings = self._settings.get(key)
            if settings is None:
                settings = self._settings[key] = detection_settings(rig, cal.camera_id)
        return detect_frame_tags(gray, rig, cal, refs, T_base_ee, settings)


def _episode_of(
    index: FrameIndex, rig_id: str, episode_id: str | None, timestamp: float
) -> EpisodeRef | None:
    """The frame's episode: the one named (404 when the rig has none of that id), else the one
    recording at ``timestamp``, if any."""
    if episode_id is None:
        return index.episode_at(rig_id, timestamp)
    ep = index.episode(rig_id, episode_id)
    if ep is None:
        raise NotFound(
            f"rig {rig_id!r} has no episode {episode_id!r}; start it first "
            f"(POST /v1/rigs/{rig_id}/episodes) or leave episode_id out",
            details={"rig_id": rig_id, "episode_id": episode_id},
        )
    return ep


def _led(gray: Gray, rig: RigConfig, cam: CameraConfig) -> float | None:
    region = rig.monitoring.led_regions.get(cam.id)
    if region is None:
        return None
    return led_intensity(
        gray, LedRegion(x=region.x, y=region.y, width=region.width, height=region.height)
    )
