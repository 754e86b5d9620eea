"""The spool index: one row per acknowledged frame, and the episode a frame belongs to; the
retention of finished rows."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import Connection, Row, bindparam, delete, exists, func, insert, select, update
from sqlalchemy.orm import Session

from service.storage.tables import Detection, Episode, Frame

#: Episode states whose frames an analysis may still read (their rows are never deleted).
_OPEN_EPISODES = ("recording", "analyzing")


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameRecord:
    pk: int
    rig_id: str
    camera_id: str
    frame_uid: str
    episode_pk: int | None
    timestamp: float
    status: str
    spool_path: str | None
    media_type: str | None
    purpose: str


@dataclass(frozen=True, slots=True, kw_only=True)
class EpisodeRef:
    """What the pipeline needs of an episode: its key, pinned version and whether it ended."""

    pk: int
    rig_id: str
    episode_id: str
    started_at: float
    ended_at: float | None
    calibration_version: int | None
    status: str
    created_at: datetime

    @property
    def ended(self) -> bool:
        return self.ended_at is not None


class FrameIndex:
    """What ingest does for every frame, in Core statements built once, over a bare
    connection (:meth:`~service.storage.db.Database.connection`): an ORM session and entities
    cost more than these statements themselves."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn

    def add_many(self, rows: Sequence[Mapping[str, object]]) -> list[int]:
        """Insert frame rows (column name -> value, as :meth:`FrameRepository.add` takes them);
        their ids, in the order given (one INSERT ... RETURNING for all on PostgreSQL; SQLite
        takes them a row at a time, in the same transaction)."""
        if not rows:
            return []
        return [int(pk) for pk in self.conn.execute(_INSERT_FRAMES, list(rows)).scalars()]

    def uid_seen(self, rig_id: str, frame_uid: str) -> bool:
        """Whether the rig already has a frame of that idempotency key."""
        found = self.conn.execute(_UID_SEEN, {"rig": rig_id, "uid": frame_uid})
        return found.first() is not None

    def episode(self, rig_id: str, episode_id: str) -> EpisodeRef | None:
        params = {"rig": rig_id, "episode": episode_id}
        row = self.conn.execute(_EPISODE_NAMED, params).first()
        return None if row is None else _episode_of_row(row)

    def episode_at(self, rig_id: str, timestamp: float) -> EpisodeRef | None:
        """The rig's episode whose span holds ``timestamp`` (one still recording has no end)."""
        row = self.conn.execute(_EPISODE_AT, {"rig": rig_id, "t": timestamp}).first()
        return None if row is None else _episode_of_row(row)


class FrameRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def add(
        self,
        *,
        rig_id: str,
        camera_id: str,
        frame_uid: str,
        episode_pk: int | None,
        timestamp: float,
        status: str,
        spool_path: str | None,
        media_type: str | None,
        received_at: datetime,
        purpose: str = "monitor",
    ) -> int:
        row = Frame(
            rig_id=rig_id,
            camera_id=camera_id,
            frame_uid=frame_uid,
            episode_pk=episode_pk,
            timestamp=timestamp,
            status=status,
            spool_path=spool_path,
            media_type=media_type,
            purpose=purpose,
            received_at=received_at,
        )
        self.s.add(row)
        self.s.flush()
        return row.id

    def by_uid(self, rig_id: str, frame_uid: str) -> FrameRecord | None:
        row = self.s.scalars(
            select(Frame).where(Frame.rig_id == rig_id, Frame.frame_uid == frame_uid)
        ).first()
        return None if row is None else _record(row)

    def get(self, pk: int) -> FrameRecord | None:
        row = self.s.get(Frame, pk)
        return None if row is None else _record(row)

    def finish(
        self, pk: int, *, now: datetime, error: str | None = None, drop_image: bool = False
    ) -> None:
        """Mark a frame processed (``failed`` with ``error``); ``drop_image`` forgets its file."""
        values: dict[str, object] = {
            "status": "failed" if error else "processed",
            "processed_at": now,
            "error": error,
        }
        if drop_image:
            values["spool_path"] = None
        self.s.execute(update(Frame).where(Frame.id == pk).values(**values))

    def queued(self) -> list[int]:
        """Every frame acknowledged ``queued`` and not processed yet, oldest first."""
        return list(
            self.s.scalars(select(Frame.id).where(Frame.status == "queued").order_by(Frame.id))
        )

    def count_queued(self, episode_pk: int) -> int:
        n = self.s.scalar(
            select(func.count())
            .select_from(Frame)
            .where(Frame.episode_pk == episode_pk, Frame.status == "queued")
        )
        return int(n or 0)

    def images_of_episode(self, episode_pk: int) -> list[tuple[int, str]]:
        rows = self.s.execute(
            select(Frame.id, Frame.spool_path).where(
                Frame.episode_pk == episode_pk,
                Frame.spool_path.is_not(None),
                Frame.status != "queued",
            )
        )
        return [(int(pk), str(p)) for pk, p in rows]

    def expired_images(self, before: datetime) -> list[tuple[int, str]]:
        """Kept images (of flagged episodes) received before ``before``."""
        rows = self.s.execute(
            select(Frame.id, Frame.spool_path).where(
                Frame.spool_path.is_not(None),
                Frame.status != "queued",
                Frame.received_at < before,
            )
        )
        return [(int(pk), str(p)) for pk, p in rows]

    def forget_images(self, pks: Sequence[int]) -> None:
        if pks:
            self.s.execute(update(Frame).where(Frame.id.in_(list(pks))).values(spool_path=None))

    def newest_per_camera(self) -> list[int]:
        """Per (rig, camera): the id of its newest frame row (the one retention keeps, so the
        camera's last frame, its stale check and the sampler's state outlive the retention)."""
        rows = self.s.scalars(select(func.max(Frame.id)).group_by(Frame.rig_id, Frame.camera_id))
        return [int(pk) for pk in rows]

    def delete_finished_before(
        self, before: datetime, *, limit: int, keep: Sequence[int] = ()
    ) -> int:
        """Retention, one batch: delete at most ``limit`` frame rows received before ``before``
        that are finished (``processed`` or ``failed``), whose image is gone (no
        ``spool_path``), that no detection still names, whose episode (if any) is analysed,
        and whose id is not in ``keep``; oldest first. Returns how many went (fewer than
        ``limit``: no more to delete). Rows still ``queued``, or of an episode recording or
        analysing, are never deleted."""
        open_episode = exists().where(
            Episode.pk == Frame.episode_pk, Episode.status.in_(_OPEN_EPISODES)
        )
        detected = exists().where(Detection.frame_id == Frame.id)
        batch = (
            select(Frame.id)
            .where(
                Frame.received_at < before,
                # processed or failed, written as NOT IN so that SQLite's planner, which has
                # no statistics, walks ix_frames_received (oldest first, as ordered) and not
                # ix_frames_status, which would read every processed row for each batch
                Frame.status.not_in(("queued", "sampled_out")),
                Frame.spool_path.is_(None),
                ~open_episode,
                ~detected,
            )
            .order_by(Frame.received_at)
            .limit(limit)
        )
        if keep:
            batch = batch.where(Frame.id.not_in(list(keep)))
        pks = list(self.s.scalars(batch))
        if not pks:
            return 0
        # the same conditions again in the DELETE: a row that changed since is left alone
        gone = self.s.execute(
            delete(Frame)
            .where(
                Frame.id.in_(pks),
                Frame.status.in_(("processed", "failed")),
                Frame.spool_path.is_(None),
                ~open_episode,
                ~detected,
            )
            .execution_options(synchronize_session=False)
        )
        return int(getattr(gone, "rowcount", 0) or 0)

    def spool_paths(self) -> list[str]:
        return [
            str(p)
            for p in self.s.scalars(select(Frame.spool_path).where(Frame.spool_path.is_not(None)))
        ]

    def last_frames(self, rig_id: str) -> dict[str, tuple[float, datetime]]:
        """Per camera: the newest frame's robot timestamp and when the service received it."""
        rows = self.s.execute(
            select(Frame.camera_id, func.max(Frame.timestamp), func.max(Frame.received_at))
            .where(Frame.rig_id == rig_id)
            .group_by(Frame.camera_id)
        )
        return {str(c): (float(t), r) for c, t, r in rows}

    def last_kept(self) -> dict[tuple[str, str], float]:
        """Per (rig, camera): the newest frame timestamp taken for analysis (sampling state)."""
        rows = self.s.execute(
            select(Frame.rig_id, Frame.camera_id, func.max(Frame.timestamp)).group_by(
                Frame.rig_id, Frame.camera_id
            )
        )
        return {(str(r), str(c)): float(t) for r, c, t in rows}

    # -- the episode of a frame -----------------------------------------------------------------

    def episode(self, rig_id: str, episode_id: str) -> EpisodeRef | None:
        return FrameIndex(self.s.connection()).episode(rig_id, episode_id)

    def episode_by_pk(self, pk: int) -> EpisodeRef | None:
        row = self.s.get(Episode, pk)
        return None if row is None else _episode(row)

    def episode_at(self, rig_id: str, timestamp: float) -> EpisodeRef | None:
        """The rig's episode whose span holds ``timestamp`` (one still recording has no end)."""
        return FrameIndex(self.s.connection()).episode_at(rig_id, timestamp)

    def recording(self, rig_id: str) -> list[EpisodeRef]:
        rows = self.s.scalars(
            select(Episode).where(Episode.rig_id == rig_id, Episode.status == "recording")
        )
        return [_episode(r) for r in rows]

    def awaiting_analysis(self) -> list[int]:
        """Episodes ended but not analysed (status ``analyzing``), oldest first."""
        return list(
            self.s.scalars(
                select(Episode.pk).where(Episode.status == "analyzing").order_by(Episode.pk)
            )
        )


def _record(row: Frame) -> FrameRecord:
    return FrameRecord(
        pk=row.id,
        rig_id=row.rig_id,
        camera_id=row.camera_id,
        frame_uid=row.frame_uid,
        episode_pk=row.episode_pk,
        timestamp=row.timestamp,
        status=row.status,
        spool_path=row.spool_path,
        media_type=row.media_type,
        purpose=row.purpose,
    )


# FrameIndex's statements: built once, executed with bound parameters.
_INSERT_FRAMES = insert(Frame).returning(Frame.id, sort_by_parameter_order=True)
_UID_SEEN = (
    select(Frame.id)
    .where(Frame.rig_id == bindparam("rig"), Frame.frame_uid == bindparam("uid"))
    .limit(1)
)
_EPISODE = select(
    Episode.pk,
    Episode.rig_id,
    Episode.episode_id,
    Episode.started_at,
    Episode.ended_at,
    Episode.calibration_version_id,
    Episode.status,
    Episode.created_at,
)
_EPISODE_NAMED = _EPISODE.where(
    Episode.rig_id == bindparam("rig"), Episode.episode_id == bindparam("episode")
)
_EPISODE_AT = (
    _EPISODE.where(
        Episode.rig_id == bindparam("rig"),
        Episode.started_at <= bindparam("t"),
        Episode.ended_at.is_(None) | (Episode.ended_at >= bindparam("t")),
    )
    .order_by(Episode.started_at.desc())
    .limit(1)
)


def _episode_of_row(
    row: Row[int, str, str, float, float | None, int | None, str, datetime],
) -> EpisodeRef:
    pk, rig_id, episode_id, started_at, ended_at, version, status, created_at = row
    return EpisodeRef(
        pk=pk,
        rig_id=rig_id,
        episode_id=episode_id,
        started_at=started_at,
        ended_at=ended_at,
        calibration_version=version,
        status=status,
        created_at=created_at,
    )


def _episode(row: Episode) -> EpisodeRef:
    return EpisodeRef(
        pk=row.pk,
        rig_id=row.rig_id,
        episode_id=row.episode_id,
        started_at=row.started_at,
        ended_at=row.ended_at,
        calibration_version=row.calibration_version_id,
        status=row.status,
        created_at=row.created_at,
    )
