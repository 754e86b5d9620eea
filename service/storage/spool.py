"""The frame spool: image files written durably before a frame is acknowledged.

A frame goes to ``<root>/<rig>/<camera>/<name>.<ext>`` by writing a temporary file in the same
directory, ``fsync``-ing it, renaming it into place and ``fsync``-ing the directory; only then
does the caller insert the frame's row and answer 202 (the ingest pipeline groups concurrent
frames: one directory fsync and one commit for a batch of renamed files). A crash before the row leaves an orphan
file, which :meth:`Spool.sweep` removes at start; a crash after it leaves a ``queued`` row whose
file is complete, which the pipeline re-queues. A full disk (ENOSPC, EDQUOT) or less free space
than ``min_free_bytes`` raises :class:`~service.errors.InsufficientStorage` (507) and leaves no
partial file; nothing written before is touched.
"""

from __future__ import annotations

import errno
import os
import shutil
import uuid
from collections.abc import Callable, Iterable
from pathlib import Path

from service.errors import InsufficientStorage

_FULL = {errno.ENOSPC, errno.EDQUOT}
_TMP = ".tmp-"


def _free_bytes(path: Path) -> int:
    return shutil.disk_usage(path).free


class Spool:
    """Durable image files under ``root``; paths handed out are relative to it.

    ``free_bytes`` (injectable for tests) answers the free space of the spool's file system.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        min_free_bytes: int = 0,
        free_bytes: Callable[[Path], int] = _free_bytes,
    ) -> None:
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self.min_free_bytes = min_free_bytes
        self._free_bytes = free_bytes

    def write(self, rig_id: str, camera_id: str, data: bytes, ext: str) -> str:
        """Write ``data`` durably; returns its path relative to the root."""
        rel = self.write_file(rig_id, camera_id, data, ext)
        try:
            self.sync_dirs([rel])
        except BaseException:
            self.delete(rel)
            raise
        return rel

    def write_file(self, rig_id: str, camera_id: str, data: bytes, ext: str) -> str:
        """Write ``data`` to a fsynced file renamed into place, WITHOUT the directory's fsync.

        The name is durable only once :meth:`sync_dirs` ran for it: group commit fsyncs each
        directory once for a batch of files (each rename before that fsync, the fsync before
        the rows' commit).
        """
        free = self._free_bytes(self.root)
        if free - len(data) < self.min_free_bytes:
            raise InsufficientStorage(
                f"the spool has {free} bytes free and keeps at least {self.min_free_bytes}; "
                "free disk space (or lower ingest.min_free_bytes), then resend the frame",
                details={"free_bytes": free, "min_free_bytes": self.min_free_bytes},
            )
        folder = self.root / rig_id / camera_id
        name = f"{uuid.uuid4().hex}.{ext}"
        tmp = folder / f"{_TMP}{name}"
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o640)
            try:
                view = memoryview(data)
                while view:
                    n = os.write(fd, view)
                    view = view[n:]
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, folder / name)
        except OSError as e:
            tmp.unlink(missing_ok=True)
            if e.errno in _FULL:
                raise _full(e) from None
            raise
        return f"{rig_id}/{camera_id}/{name}"

    def sync_dirs(self, rels: Iterable[str]) -> None:
        """fsync, once each, the directories of the files ``rels`` (made by :meth:`write_file`)."""
        # rels made by write_file: no need to resolve them (path() does, for rels from rows)
        for folder in sorted({(self.root / r).parent for r in rels}):
            try:
                _fsync_dir(folder)
            except OSError as e:
                if e.errno in _FULL:
                    raise _full(e) from None
                raise

    def path(self, rel: str) -> Path:
        p = (self.root / rel).resolve()
        if self.root not in p.parents:
            raise ValueError(f"spool path {rel!r} leaves the spool")
        return p

    def read(self, rel: str) -> bytes:
        return self.path(rel).read_bytes()

    def delete(self, rel: str) -> None:
        self.path(rel).unlink(missing_ok=True)

    def sweep(self, referenced: Iterable[str]) -> int:
        """Remove temporary files and files no row references; returns how many were removed."""
        keep = {str(self.path(r)) for r in referenced}
        removed = 0
        for p in self.root.rglob("*"):
            if p.is_file() and (p.name.startswith(_TMP) or str(p) not in keep):
                p.unlink(missing_ok=True)
                removed += 1
        return removed


def _full(e: OSError) -> InsufficientStorage:
    return InsufficientStorage(
        f"the spool's disk is full ({os.strerror(e.errno or 0)}); free disk space, "
        "then resend the frame",
        details={"errno": errno.errorcode.get(e.errno or 0, str(e.errno))},
    )


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
