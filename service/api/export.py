"""Calibration versions as files, for tools that read files (and for keeping them in git).

Layout (stable; every file written atomically, a version's folder created by one rename)::

    DIR/<rig>/v<id>/<camera>.calwatch.yaml   API.md's camera object (calwatch calibrate's format)
    DIR/<rig>/v<id>/<camera>.ros.yaml        ROS camera_info YAML (camera_calibration_parsers)
    DIR/<rig>/v<id>/<camera>.opencv.yaml     OpenCV FileStorage YAML
    DIR/<rig>/v<id>/<camera>.cameramodel     mrcal's format (cameras mrcal can hold: not fisheye)
    DIR/<rig>/v<id>/camchain.kalibr.yaml     Kalibr camchain of the cameras Kalibr can hold
                                             (the others named in its first comment lines)
    DIR/<rig>/v<id>/report.json              GET .../calibrations/<id>/report
    DIR/<rig>/v<id>/report.html              the same page with its plots
    DIR/<rig>/v<id>/version.json             the version object (status as of the last export)
    DIR/<rig>/index.json                     every version: id, status, source, times
    DIR/<rig>/active -> v<id>                symlink to the active version (absent without one)

Versions never change apart from their status, so a version's folder is written once; later
exports rewrite only ``version.json``, ``index.json`` and ``active``. :class:`ExportWatcher`
keeps ``export_dir`` current from inside the daemon: it exports at start and whenever a rig's
active version or newest version changes (any activation path: API, recalibration, another
daemon on the same database), checking every ``interval_s``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.api.render import version_json
from service.api.reports import version_report_html, version_report_json
from service.calibration.formats import (
    UnsupportedByFormat,
    to_calwatch_yaml,
    to_kalibr_yaml,
    to_mrcal_cameramodel,
    to_opencv_yaml,
    to_ros_yaml,
)
from service.calibration.model import CameraCalibration
from service.storage import Database, VersionRecord

log = logging.getLogger("calwatch.export")

FORMATS: dict[str, Callable[[Any], str]] = {
    "calwatch": to_calwatch_yaml,
    "ros": to_ros_yaml,
    "opencv": to_opencv_yaml,
}
_PAGE = 500


@dataclass(frozen=True, slots=True, kw_only=True)
class RigExport:
    """What one export of one rig did."""

    rig_id: str
    folder: Path
    versions: int
    written: int
    active: int | None


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _dump(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=False, allow_nan=False) + "\n"


def all_versions(db: Database, rig_id: str) -> list[VersionRecord]:
    """Every version of the rig, oldest first (NotFound for an unknown rig)."""
    out: list[VersionRecord] = []
    with db.read() as uow:
        while True:
            page = uow.calibrations.history(rig_id, limit=_PAGE, offset=len(out))
            out.extend(page)
            if len(page) < _PAGE:
                break
    return sorted(out, key=lambda v: v.id)


def _tool_files(cams: tuple[CameraCalibration, ...]) -> dict[str, str]:
    """mrcal and Kalibr files of the cameras those formats can hold, by file name."""
    out: dict[str, str] = {}
    fits: list[CameraCalibration] = []
    left_out: list[str] = []
    for c in cams:
        with contextlib.suppress(UnsupportedByFormat):  # a fisheye: mrcal has no such model
            out[f"{c.camera_id}.cameramodel"] = to_mrcal_cameramodel(c)
        try:
            to_kalibr_yaml([c])
            fits.append(c)
        except UnsupportedByFormat as e:
            left_out.append(f"# left out: {e.message}")
    if fits:
        out["camchain.kalibr.yaml"] = "".join(ln + "\n" for ln in left_out) + to_kalibr_yaml(fits)
    return out


def _write_version(rig_dir: Path, v: VersionRecord) -> bool:
    """The version's immutable files, in a folder that appears whole; False if it existed."""
    final = rig_dir / f"v{v.id}"
    if final.is_dir():
        return False
    tmp = Path(tempfile.mkdtemp(dir=rig_dir, prefix=f".v{v.id}.", suffix=".tmp"))
    try:
        for c in v.cameras:
            for fmt, dump in FORMATS.items():
                (tmp / f"{c.camera_id}.{fmt}.yaml").write_text(dump(c), encoding="utf-8")
        for name, text in _tool_files(v.cameras).items():
            (tmp / name).write_text(text, encoding="utf-8")
        (tmp / "report.json").write_text(_dump(version_report_json(v)), encoding="utf-8")
        (tmp / "report.html").write_text(version_report_html(v), encoding="utf-8")
        for p in tmp.iterdir():
            with open(p, "rb") as f:
                os.fsync(f.fileno())
        os.rename(tmp, final)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        if final.is_dir():  # another exporter of the same folder was first: same content
            return False
        raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return True


def _point_active(rig_dir: Path, active: int | None) -> None:
    link = rig_dir / "active"
    if active is None:
        if link.is_symlink():
            link.unlink()
        return
    tmp = rig_dir / f".active.{os.getpid()}.{threading.get_ident()}.tmp"
    tmp.unlink(missing_ok=True)
    os.symlink(f"v{active}", tmp)
    os.replace(tmp, link)


def export_rig(
    db: Database, rig_id: str, out_dir: str | Path, *, progress: Callable[[str], None] | None = None
) -> RigExport:
    """Write every version of ``rig_id`` under ``out_dir/<rig>/`` (see the module docstring)."""
    versions = all_versions(db, rig_id)
    rig_dir = Path(out_dir) / rig_id
    rig_dir.mkdir(parents=True, exist_ok=True)
    written = 0
    for v in versions:
        if _write_version(rig_dir, v):
            written += 1
            if progress:
                progress(f"v{v.id} ({v.source}, {len(v.cameras)} cameras)")
        _write_atomic(rig_dir / f"v{v.id}" / "version.json", _dump(version_json(v)))
    index = [
        {
            "id": v.id,
            "status": v.status,
            "source": v.source,
            "created_at": version_json(v)["created_at"],
            "activated_at": version_json(v)["activated_at"],
            "cameras": [c.camera_id for c in v.cameras],
            "folder": f"v{v.id}",
        }
        for v in versions
    ]
    _write_atomic(rig_dir / "index.json", _dump({"rig_id": rig_id, "versions": index}))
    active = next((v.id for v in versions if v.status == "active"), None)
    _point_active(rig_dir, active)
    return RigExport(
        rig_id=rig_id, folder=rig_dir, versions=len(versions), written=written, active=active
    )


class ExportWatcher:
    """Keeps ``out_dir`` current: every rig exported at start and after each change."""

    def __init__(
        self, *, db: Database, rig_ids: list[str], out_dir: str | Path, interval_s: float = 2.0
    ) -> None:
        self.db = db
        self.rig_ids = rig_ids
        self.out_dir = Path(out_dir)
        self.interval_s = interval_s
        self._seen: dict[str, tuple[int | None, str | None, int | None]] = {}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def _signature(self, rig_id: str) -> tuple[int | None, str | None, int | None]:
        with self.db.read() as uow:
            active = uow.calibrations.active(rig_id)
            newest = uow.calibrations.history(rig_id, limit=1)
        return (
            active.id if active else None,
            active.activated_at.isoformat() if active and active.activated_at else None,
            newest[0].id if newest else None,
        )

    def sync(self) -> list[RigExport]:
        """Export every rig whose active or newest version changed since the last sync."""
        done = []
        with self._lock:
            for rig_id in self.rig_ids:
                sig = self._signature(rig_id)
                if self._seen.get(rig_id) == sig:
                    continue
                done.append(export_rig(self.db, rig_id, self.out_dir))
                self._seen[rig_id] = sig
        return done

    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._loop, name="calwatch-export", daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.sync()
            except Exception:
                log.exception(
                    "export to %s failed; retrying in %.0f s", self.out_dir, self.interval_s
                )
            self._stop.wait(self.interval_s)
