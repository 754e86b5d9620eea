"""Offline intrinsics jobs: images spooled, then calibrated by a background worker thread.

``POST .../cameras/{cam}/intrinsics`` writes the images under :func:`jobs_dir` and a
``queued`` job row before it answers 202, so an accepted job survives a restart: at start
(:meth:`IntrinsicsJobs.resume`) jobs left ``running`` are queued again and the worker runs every
queued job, oldest first. One worker thread (the solve is CPU-bound and the machine has few
cores); at most ``max_pending`` unfinished jobs, beyond which a submit is 429.

A job's result is a candidate version (``source: intrinsics``): the camera's new intrinsics,
its mounting, parent and clock offset kept from the active version (or, without one, the
configured nominal mounting), every other camera copied from the active version; its
``validation`` holds the solve (rms, per-view errors, coverage, frames rejected and why) and the
plottable report.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import threading
from pathlib import Path
from typing import Any

import numpy as np

from service.api.reports import report_document
from service.calibration.intrinsics import calibrate_intrinsics
from service.calibration.model import CameraCalibration
from service.calibration.report import intrinsics_report
from service.config import Settings, nominal_cameras
from service.errors import CalwatchError, QueueFull
from service.storage import Database
from service.vision.charuco import decode_image

log = logging.getLogger("calwatch.jobs")

KIND = "intrinsics"
#: Unfinished jobs beyond which a submit answers 429.
MAX_PENDING = 8


def jobs_dir(settings: Settings) -> Path:
    """``jobs/`` beside the frame spool (the spool's sweep owns every file inside it)."""
    spool = Path(settings.spool_dir).resolve()
    return spool.parent / "jobs"


class IntrinsicsJobs:
    """The worker and its queue (the queue is the jobs table itself)."""

    def __init__(self, *, db: Database, settings: Settings, max_pending: int = MAX_PENDING) -> None:
        self.db = db
        self.settings = settings
        self.max_pending = max_pending
        self.spool = jobs_dir(settings)
        self._wake = threading.Condition()
        self._pending_wake = False
        self._busy = False
        self._closed = False
        self._thread: threading.Thread | None = None

    # -- submitting -------------------------------------------------------------------------

    def check_room(self) -> None:
        """QueueFull (429) when ``max_pending`` jobs are unfinished."""
        with self.db.read() as uow:
            n = len(uow.jobs.unfinished(kind=KIND))
        if n >= self.max_pending:
            raise QueueFull(
                f"{n} intrinsics jobs are waiting or running (at most {self.max_pending}); "
                "retry once one has finished",
                retry_after_s=30.0,
            )

    def submit(
        self, rig_id: str, camera_id: str, images: list[tuple[str, bytes]], token: str
    ) -> int:
        """Spool ``images`` (name, encoded bytes) and queue the job; returns its id."""
        folder = self.spool / token
        folder.mkdir(parents=True, exist_ok=False)
        paths = []
        try:
            for i, (_name, data) in enumerate(images):
                p = folder / f"{i:04d}.img"
                _write_durable(p, data)
                paths.append(str(p))
            with self.db.write() as uow:
                job = uow.jobs.create(
                    rig_id,
                    kind=KIND,
                    camera_id=camera_id,
                    input={"images": paths, "names": [n for n, _ in images], "dir": str(folder)},
                )
        except BaseException:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        self.wake()
        return job.id

    # -- the worker -------------------------------------------------------------------------

    def resume(self) -> None:
        """At start: jobs a stopped daemon left running are queued again, and the worker runs.

        A database that cannot answer yet (not migrated, unreachable) does not stop the
        daemon from starting (readyz says what is wrong); the jobs wait for the next start.
        """
        try:
            with self.db.write() as uow:
                for j in uow.jobs.unfinished(kind=KIND):
                    if j.state == "running":
                        uow.jobs.requeue(j.id)
        except Exception as e:
            log.warning("intrinsics jobs not resumed: the database is not usable (%s)", e)
            return
        self.wake()

    def wake(self) -> None:
        with self._wake:
            if self._closed:
                return
            self._pending_wake = True
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._loop, name="calwatch-intrinsics-jobs", daemon=True
                )
                self._thread.start()
            self._wake.notify_all()

    def join(self, timeout_s: float = 120.0) -> bool:
        """Wait until no job is queued or running (tests, shutdown); False on time-out."""
        with self._wake:
            return self._wake.wait_for(
                lambda: not self._busy and not self._pending_wake, timeout=timeout_s
            )

    def close(self) -> None:
        with self._wake:
            self._closed = True
            self._wake.notify_all()
            t = self._thread
        if t is not None:
            t.join(timeout=5.0)

    def _loop(self) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(lambda: self._pending_wake or self._closed)
                if self._closed:
                    return
                self._pending_wake = False
                self._busy = True
            try:
                while not self._closed and self._run_next():
                    pass
            except Exception:
                log.exception("the intrinsics job worker failed; it retries on the next job")
            finally:
                with self._wake:
                    self._busy = False
                    self._wake.notify_all()

    def _run_next(self) -> bool:
        with self.db.write() as uow:
            job = uow.jobs.claim_next(kind=KIND)
        if job is None:
            return False
        try:
            self._run(job.id, job.rig_id, str(job.camera_id), job.input)
            _discard(job.input)
        except CalwatchError as e:
            with self.db.write() as uow:
                uow.jobs.fail(job.id, error={"code": e.code, "message": e.message})
        except Exception as e:
            log.exception("intrinsics job %d failed", job.id)
            with self.db.write() as uow:
                uow.jobs.fail(
                    job.id,
                    error={
                        "code": "internal_error",
                        "message": f"the job failed unexpectedly ({type(e).__name__}); "
                        "the service log has the details",
                    },
                )
        else:
            return True
        _discard(job.input)
        return True

    def _run(self, job_id: int, rig_id: str, camera_id: str, inp: dict[str, Any]) -> None:
        rig = self.settings.rig(rig_id)
        cam_cfg = rig.camera(camera_id) if rig else None
        if rig is None or rig.board is None or cam_cfg is None:
            raise CalibrationInputGone(
                f"rig {rig_id!r} or its camera {camera_id!r} or board is no longer configured"
            )
        images = []
        for p in inp["images"]:
            try:
                data = Path(p).read_bytes()
            except OSError:
                raise CalibrationInputGone(f"the spooled image {p} is gone") from None
            images.append(decode_image(data, Path(p).name))
        names = [str(n) for n in inp["names"]]
        result = calibrate_intrinsics(images, rig.board.spec(), cam_cfg.model, names=names)
        model = result.camera
        scaled = (model.width, model.height) != (cam_cfg.width, cam_cfg.height)
        if scaled:
            model = model.scaled(cam_cfg.width, cam_cfg.height)
        solve = result.to_json()
        doc = report_document(intrinsics_report(result, camera_id))
        with self.db.write() as uow:
            active = uow.calibrations.active(rig_id)
            previous = active.camera(camera_id) if active else None
            mount = "active version"
            if previous is None:
                previous = next(c for c in nominal_cameras(rig) if c.camera_id == camera_id)
                mount = "nominal (configuration)"
            new_cam = dataclasses.replace(previous, intrinsics=model, rms_px=result.rms_px)
            others: list[CameraCalibration] = [
                c for c in (active.cameras if active else ()) if c.camera_id != camera_id
            ]
            order = [c.id for c in rig.cameras]
            cams = sorted(
                [*others, new_cam],
                key=lambda c: order.index(c.camera_id) if c.camera_id in order else len(order),
            )
            validation = {
                "kind": KIND,
                "camera_id": camera_id,
                "job_id": job_id,
                "passed": result.verdict != "suspect",
                "verdict": result.verdict,
                "rms_px": result.rms_px,
                "mounting_from": mount,
                "image_size": [result.camera.width, result.camera.height],
                "scaled_to": [cam_cfg.width, cam_cfg.height] if scaled else None,
                "intrinsics": solve,
                "report": doc,
            }
            v = uow.calibrations.create(
                rig_id,
                cameras=cams,
                tag_references=active.tag_references if active else (),
                source="intrinsics",
                validation=_json_safe(validation),
                note=f"intrinsics of {camera_id} from job {job_id} ({len(images)} images)",
            )
            uow.jobs.succeed(job_id, result_version=v.id, report=_json_safe(solve))


class CalibrationInputGone(CalwatchError):
    """What a queued job needs is no longer there (config changed, spool emptied)."""

    code = "job_input_gone"
    http_status = 409


def _json_safe(v: Any) -> Any:
    if isinstance(v, float) and not np.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _write_durable(path: Path, data: bytes) -> None:
    """Write, fsync and rename: a spooled image is whole or absent."""
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def _discard(inp: dict[str, Any]) -> None:
    """A finished job's spooled images are no longer needed."""
    folder = inp.get("dir")
    if folder:
        shutil.rmtree(folder, ignore_errors=True)
