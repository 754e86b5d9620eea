"""Group commit of frame rows (``service.daemon.pipeline._GroupCommit``) on SQLite and
PostgreSQL: a batch shares one directory fsync and one commit, each caller gets its own row or
its own error, and a failed batch fails every caller in it and stores nothing."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
from ingest_rig import RIG
from sqlalchemy.exc import IntegrityError
from test_ingest_storage import T0, _setup

from service.daemon.pipeline import _GroupCommit, _Row
from service.errors import InsufficientStorage, NotFound
from service.storage import Database
from service.storage.spool import Spool

SYNC_WAIT_S = 30.0  # a bound on waiting for the other threads, not a timing


class _GatedSpool(Spool):
    """A spool whose first directory fsync waits for ``gate``: the first caller leads and
    holds the batch open while the others queue behind it; later calls are counted."""

    def __init__(self, root: Path) -> None:
        super().__init__(root)
        self.gate = threading.Event()
        self.entered = threading.Event()
        self.batches: list[int] = []
        self.fail: BaseException | None = None

    def sync_dirs(self, rels: Any) -> None:
        rels = list(rels)
        self.batches.append(len(rels))
        if len(self.batches) == 1:
            self.entered.set()
            assert self.gate.wait(SYNC_WAIT_S)
        if self.fail is not None and len(self.batches) > 1:
            raise self.fail
        super().sync_dirs(rels)


def _row(spool: Spool, uid: str, k: int, episode_id: str | None = None) -> _Row:
    rel = spool.write_file(RIG, "fixed", b"\x89PNG frame %d" % k, "png")
    return _Row(
        rig_id=RIG,
        camera_id="fixed",
        frame_uid=uid,
        episode_id=episode_id,
        timestamp=T0 + k,
        spool_path=rel,
        media_type="image/png",
    )


def _run(gc: _GroupCommit, spool: _GatedSpool, rows: list[_Row]) -> list[Any]:
    """The first row leads (and blocks in its fsync); the rest queue, then form one batch."""
    out: list[Any] = [None] * len(rows)

    def call(i: int) -> None:
        try:
            out[i] = gc.commit(rows[i])
        except Exception as e:
            out[i] = e

    first = threading.Thread(target=call, args=(0,))
    first.start()
    assert spool.entered.wait(SYNC_WAIT_S)
    rest = [threading.Thread(target=call, args=(i,)) for i in range(1, len(rows))]
    for t in rest:
        t.start()
    with gc._cv:  # every follower queued behind the blocked leader
        assert gc._cv.wait_for(lambda: len(gc._waiting) == len(rows) - 1, SYNC_WAIT_S)
    spool.gate.set()
    for t in [first, *rest]:
        t.join(SYNC_WAIT_S)
    return out


def test_one_batch_each_caller_its_row_or_its_error(migrated_db: Any, tmp_path: Path) -> None:
    db: Database = migrated_db
    _, ep_pk = _setup(db)
    spool = _GatedSpool(tmp_path / "spool")
    gc = _GroupCommit(db, spool)
    rows = [
        _row(spool, "lead", 0),
        _row(spool, "a", 1, episode_id="ep-1"),
        _row(spool, "b", 2),
        _row(spool, "a", 3),  # the same frame_id as a row of the same batch
        _row(spool, "c", 4, episode_id="no-such-episode"),
        _row(spool, "d", 5),
    ]
    out = _run(gc, spool, rows)
    assert spool.batches[:2] == [1, 5]  # the followers' rows went in as one batch
    assert isinstance(out[4], NotFound)
    assert "no-such-episode" in str(out[4])
    dup = [i for i in (1, 3) if isinstance(out[i], IntegrityError)]
    assert len(dup) == 1  # one of the two "a" rows is stored, the other caller is told
    ok = [i for i in range(len(rows)) if isinstance(out[i], int)]
    assert sorted(ok) == sorted({0, 1, 2, 3, 5} - set(dup))
    assert len({out[i] for i in ok}) == len(ok)
    with db.read() as uow:
        stored = {uow.frames.get(out[i]).frame_uid for i in ok}  # type: ignore[union-attr]
        assert stored == {"lead", "a", "b", "d"}
        assert set(uow.frames.queued()) == {out[i] for i in ok}
        named = uow.frames.by_uid(RIG, "a")
        assert named is not None
        assert named.episode_pk == (ep_pk if dup == [3] else None)


def test_a_failed_batch_fails_every_caller_and_stores_nothing(
    migrated_db: Any, tmp_path: Path
) -> None:
    db: Database = migrated_db
    _setup(db)
    spool = _GatedSpool(tmp_path / "spool")
    spool.fail = InsufficientStorage("the spool's disk is full (test)")
    gc = _GroupCommit(db, spool)
    rows = [_row(spool, f"u{k}", k) for k in range(4)]
    out = _run(gc, spool, rows)
    assert isinstance(out[0], int)  # the leader's own batch went through before the failure
    assert all(isinstance(e, InsufficientStorage) for e in out[1:])
    with db.read() as uow:
        assert uow.frames.queued() == [out[0]]


@pytest.mark.parametrize("n", [1, 8])
def test_every_committed_row_is_durable_once_commit_returns(
    migrated_db: Any, tmp_path: Path, n: int
) -> None:
    db: Database = migrated_db
    _setup(db)
    spool = Spool(tmp_path / "spool")
    gc = _GroupCommit(db, spool)
    pks: list[int] = []
    lock = threading.Lock()

    def call(k: int) -> None:
        pk = gc.commit(_row(spool, f"f{k}", k))
        with lock:
            pks.append(pk)

    threads = [threading.Thread(target=call, args=(k,)) for k in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(SYNC_WAIT_S)
    assert len(set(pks)) == n
    with db.read() as uow:
        for pk in pks:
            f = uow.frames.get(pk)
            assert f is not None and f.spool_path is not None
            assert spool.path(f.spool_path).is_file()
