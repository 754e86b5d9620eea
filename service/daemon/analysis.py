"""Flow 3 of ARCHITECTURE.md: an ended episode's analysis, once its last frame is processed.

:meth:`EpisodeAnalyzer.analyse` loads the episode's detections and robot states and its pinned
version (with the references established for it), runs ``service.monitoring.analyze_episode``
(and the LED skew test where ``monitoring.led_regions`` is configured), and writes in ONE
transaction: the metrics, the references the version lacked, the episode's verdict
(``ok|flagged|insufficient_data``) and the alerts with their outbox entries. The episode's
images are then deleted, unless it is flagged and ``ingest.keep_flagged_images`` holds.

A background thread analyses episodes it is told about (:meth:`notify`) and, every
``poll_s``, any ended episode with no queued frame left (an end that arrived after the last
frame, or a restart), and applies retention once an hour.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np

from service.alerts.episode_alerts import record_camera_health, record_episode_alerts
from service.calibration.model import PARENT_EE, TagReference
from service.config import RigConfig, Settings
from service.monitoring import (
    EeTag,
    FrameTags,
    Metric,
    RobotTrajectory,
    Thresholds,
    analyze_episode,
    led_transitions,
    temporal_skews,
)
from service.storage import Database
from service.storage.repos.metrics import MetricIn
from service.storage.spool import Spool
from service.vision.apriltag import TagDetection

log = logging.getLogger("calwatch.analysis")

#: Robot states this far outside an episode's span still enter its analysis (interpolation).
STATE_MARGIN_S = 1.0
RETENTION_EVERY_S = 3600.0
STALENESS_EVERY_S = 2.0


def tag_json(d: TagDetection) -> dict[str, Any]:
    """A detection as stored (``detections.data.tags[]``)."""
    return {
        "id": d.tag_id,
        "corners_px": d.corners_px.tolist(),
        "T_cam_tag": d.T_cam_tag.tolist(),
        "reprojection_error_px": d.reprojection_error_px,
        "decision_margin": d.decision_margin,
        "size_m": d.size_m,
        "from_roi": d.from_roi,
    }


def tag_detection(d: dict[str, Any]) -> TagDetection:
    """Inverse of :func:`tag_json`."""
    return TagDetection(
        tag_id=int(d["id"]),
        corners_px=np.asarray(d["corners_px"], dtype=np.float64),
        T_cam_tag=np.asarray(d["T_cam_tag"], dtype=np.float64),
        reprojection_error_px=float(d["reprojection_error_px"]),
        decision_margin=float(d["decision_margin"]),
        size_m=float(d["size_m"]),
        from_roi=bool(d.get("from_roi", False)),
    )


def thresholds_of(rig: RigConfig) -> Thresholds:
    t = rig.thresholds
    return Thresholds(
        fixed_tag_drift_mm=t.fixed_tag_drift_mm,
        wrist_discrepancy_mm=t.wrist_discrepancy_mm,
        wrist_window_episodes=t.wrist_window_episodes,
        temporal_offset_ms=t.temporal_offset_ms,
        ee_projection_px=t.ee_projection_px,
    )


def led_metrics(rig: RigConfig, frames: Sequence[tuple[str, float, float]]) -> list[Metric]:
    """``temporal_skew_ms`` per camera from ``(camera_id, timestamp_s, led_level)`` samples,
    or nothing when the reference camera saw no blink in this episode."""
    series: dict[str, tuple[list[float], list[float]]] = {}
    for cam, t, level in frames:
        s = series.setdefault(cam, ([], []))
        s[0].append(t)
        s[1].append(level)
    if len(series) < 2:
        return []
    mon = rig.monitoring
    ref = mon.led_reference_camera or next(
        (c.id for c in rig.cameras if c.id in series), sorted(series)[0]
    )
    if ref not in series:
        return []
    t_ref, _ = led_transitions(*series[ref], exposure_s=mon.led_exposure_s)
    if t_ref.size == 0:
        return []
    return temporal_skews(
        {k: (np.asarray(v[0]), np.asarray(v[1])) for k, v in series.items()},
        reference_camera=ref,
        threshold_ms=rig.thresholds.temporal_offset_ms,
        exposure_s=mon.led_exposure_s,
    )


class EpisodeAnalyzer:
    """Runs episode analyses (one at a time) and retention, on its own thread."""

    def __init__(
        self,
        *,
        settings: Settings,
        db: Database,
        spool: Spool,
        poll_s: float = 1.0,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.settings = settings
        self.db = db
        self.spool = spool
        self.poll_s = poll_s
        self.clock = clock or db.clock
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()  # one analysis at a time
        self._thread: threading.Thread | None = None
        self._last_retention = float("-inf")
        self._last_staleness = float("-inf")
        self._purge: list[str] = []  # spool files whose rows no longer reference them
        self._purge_lock = threading.Lock()

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="calwatch-analysis", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(10.0)
            self._thread = None

    def notify(self, episode_pk: int) -> None:
        """A frame of this episode was processed (or it ended): look at it soon."""
        self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.poll_s)
            self._wake.clear()
            if self._stop.is_set():
                return
            try:
                self.run_pending()
                now = self.clock()
                if now - self._last_staleness >= STALENESS_EVERY_S:
                    self._last_staleness = now
                    self.check_staleness()
                if now - self._last_retention >= self.retention_every_s():
                    self._last_retention = now
                    self.apply_retention()
            except Exception:
                log.exception("episode analysis pass failed; retrying at the next one")

    def run_pending(self) -> list[str]:
        """Analyse every ended episode with no queued frame; returns their verdicts."""
        with self.db.read() as uow:
            waiting = uow.frames.awaiting_analysis()
        out = []
        for pk in waiting:
            verdict = self.analyse(pk)
            if verdict is not None:
                out.append(verdict)
        self.purge()
        return out

    def purge(self) -> int:
        """Delete the image files of analysed episodes (their rows forgot them already)."""
        with self._purge_lock:
            paths, self._purge = self._purge, []
        for rel in paths:
            self.spool.delete(rel)
        return len(paths)

    def analyse(self, episode_pk: int) -> str | None:
        """Analyse one episode if it is ready; returns its status, or None if not ready."""
        with self._lock:
            return self._analyse(episode_pk)

    def _analyse(self, episode_pk: int) -> str | None:
        with self.db.read() as uow:
            ep = uow.frames.episode_by_pk(episode_pk)
            if ep is None or ep.status != "analyzing" or ep.ended_at is None:
                return None
            if uow.frames.count_queued(episode_pk) > 0:
                return None
            rig = self.settings.rig(ep.rig_id)
            version = (
                uow.calibrations.get(ep.rig_id, ep.calibration_version)
                if ep.calibration_version is not None
                else None
            )
            # the version's tag_references include those established for it since
            dets = uow.detections.of_episode(episode_pk)
            t, T = uow.robot_states.between(
                ep.rig_id,
                ep.started_at - STATE_MARGIN_S,
                ep.ended_at + STATE_MARGIN_S,
                arrival_order=True,
            )
            history: dict[str, list[float | None]] = {}
            if version is not None and rig is not None:
                for cal in version.cameras:
                    if cal.parent == PARENT_EE:
                        history[cal.camera_id] = uow.metrics.history(
                            ep.rig_id,
                            version_id=version.id,
                            camera_id=cal.camera_id,
                            kind="wrist_discrepancy_mm",
                            before_pk=episode_pk,
                            limit=max(rig.thresholds.wrist_window_episodes - 1, 0),
                        )

        metrics: list[Metric] = []
        new_refs: list[TagReference] = []
        if version is not None and rig is not None:
            frames = [
                FrameTags(
                    camera_id=d.camera_id,
                    timestamp_s=d.timestamp,
                    detections=tuple(tag_detection(x) for x in d.data.get("tags", [])),
                )
                for d in dets
            ]
            # in arrival order: a step of the robot's clock is found, and the time it covered
            # twice left out (RobotTrajectory.from_arrivals); the metrics say so
            robot = RobotTrajectory.from_arrivals(t, T) if t.size >= 2 else None
            if robot is not None and robot.times_s.size < 2:
                robot = None
            ee_tag = (
                EeTag(
                    tag_id=rig.ee_tag.id, size_m=rig.ee_tag.size, T_ee_tag=rig.ee_tag.T_ee_tag.T()
                )
                if rig.ee_tag is not None
                else None
            )
            cams = [c for c in version.cameras if rig.camera(c.camera_id) is not None]
            result = analyze_episode(
                cams,
                frames,
                robot,
                list(version.tag_references),
                fixed_tag_ids=frozenset(rig.fixed_tags.ids if rig.fixed_tags else ()),
                thresholds=thresholds_of(rig),
                ee_tag=ee_tag,
                wrist_history_mm=history,
            )
            metrics = list(result.metrics)
            new_refs = [
                TagReference(
                    tag_id=r.tag_id,
                    camera_id=r.camera_id,
                    T_base_tag=r.T_base_tag,
                    n_frames=r.n_frames,
                )
                for r in result.references_established
            ]
            if rig.monitoring.led_regions:
                led = [
                    (d.camera_id, d.timestamp, float(d.data["led"]))
                    for d in dets
                    if "led" in d.data
                ]
                metrics += led_metrics(rig, led)

        flagged = any(m.flagged for m in metrics)
        measured = any(m.value is not None for m in metrics)
        status = "flagged" if flagged else ("ok" if measured else "insufficient_data")
        keep_images = flagged and self.settings.ingest.keep_flagged_images
        with self.db.write() as uow:
            if uow.metrics.lock_episode(episode_pk) != "analyzing":
                return None  # another analysis won
            now = uow.now()
            uow.metrics.record(
                rig_id=ep.rig_id,
                episode_pk=episode_pk,
                version_id=version.id if version else None,
                metrics=[_metric_in(m) for m in metrics],
                status=status,
                flagged=flagged,
                timestamp=ep.ended_at,
                now=now,
            )
            if version is not None and new_refs:
                uow.metrics.add_references(
                    rig_id=ep.rig_id,
                    version_id=version.id,
                    references=new_refs,
                    episode_pk=episode_pk,
                    now=now,
                )
            record_episode_alerts(
                uow, rig_id=ep.rig_id, episode_id=ep.episode_id, metrics=metrics, now=now
            )
            images = [] if keep_images else uow.frames.images_of_episode(episode_pk)
            uow.frames.forget_images([pk for pk, _ in images])
        with self._purge_lock:
            self._purge.extend(rel for _, rel in images)  # deleted off the verdict's path
        log.info(
            "episode %s/%s analysed: %s (%d metrics)",
            ep.rig_id,
            ep.episode_id,
            status,
            len(metrics),
        )
        return status

    def check_staleness(self) -> list[str]:
        """Fire (or resolve) ``camera_stale`` per camera: stale when an episode of its rig
        records and it sent no frame for ``monitoring.stale_after_s`` (the service clock).
        Returns the cameras found stale, as ``rig/camera``."""
        now = datetime.fromtimestamp(self.clock(), UTC)
        stale_now: list[str] = []
        with self.db.write() as uow:
            for rig in self.settings.rigs:
                recording = uow.frames.recording(rig.id)
                since = min((e.created_at for e in recording), default=None)
                last = uow.frames.last_frames(rig.id)
                limit = rig.monitoring.stale_after_s
                for cam in rig.cameras:
                    seen = last.get(cam.id)
                    stale = False
                    if since is not None:
                        ref = max(seen[1], since) if seen else since
                        stale = (now - ref).total_seconds() > limit
                    if stale:
                        stale_now.append(f"{rig.id}/{cam.id}")
                    record_camera_health(
                        uow,
                        rig_id=rig.id,
                        camera_id=cam.id,
                        stale=stale,
                        last_frame_at=seen[1] if seen else None,
                        stale_after_s=limit,
                        now=now,
                    )
        return stale_now

    def retention_every_s(self) -> float:
        """How often retention runs: hourly, or a tenth of the shortest retention period when
        that is shorter (a retention of minutes is then kept to within a tenth of itself)."""
        ing = self.settings.ingest
        shortest_s = 86400.0 * min(ing.retention_days, ing.image_retention_days)
        return min(RETENTION_EVERY_S, max(1.0, shortest_s / 10.0))

    def apply_retention(self, *, frame_batch: int = 5000) -> dict[str, int]:
        """Delete robot states and detections past ``ingest.retention_days``, kept images
        past ``ingest.image_retention_days``, then finished frame rows past
        ``ingest.retention_days`` (image gone, no detection left, episode analysed; each
        camera's newest row kept), ``frame_batch`` rows a transaction so no lock is held
        long. Metrics and versions are kept."""
        ing = self.settings.ingest
        now_s = self.clock()
        now = datetime.fromtimestamp(now_s, UTC)
        cutoff = now - timedelta(days=ing.retention_days)
        with self.db.write() as uow:
            states = uow.robot_states.delete_received_before(cutoff)
            dets = uow.detections.delete_before(cutoff)
            images = uow.frames.expired_images(now - timedelta(days=ing.image_retention_days))
            uow.frames.forget_images([pk for pk, _ in images])
        for _, rel in images:
            self.spool.delete(rel)
        with self.db.read() as uow:
            keep = uow.frames.newest_per_camera()
        frames = 0
        while True:
            with self.db.write() as uow:
                n = uow.frames.delete_finished_before(cutoff, limit=frame_batch, keep=keep)
            frames += n
            if n < frame_batch:
                break
        return {
            "robot_states": states,
            "detections": dets,
            "images": len(images),
            "frames": frames,
        }


def _jsonable(v: Any) -> Any:
    """Metric details as JSON holds them (numpy scalars and arrays to numbers and lists)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def _metric_in(m: Metric) -> MetricIn:
    return MetricIn(
        camera_id=m.camera_id,
        kind=m.kind,
        value=m.value,
        unit=m.unit,
        threshold=m.threshold,
        flagged=m.flagged,
        n_samples=m.n_samples,
        detail=_jsonable(dict(m.detail)),
    )
