"""The database schema: one ORM class per table (migrations in ``migrations/`` create them).

Times the service stamps itself (``created_at``, ``activated_at``...) are aware UTC datetimes;
times that come from the rig (``started_at``, frame and robot-state ``timestamp``) are float
seconds in robot time, as the API gives them. Numbers the core needs (poses, calibrations,
detections) are JSON in API.md's shapes.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    Boolean,
    CheckConstraint,
    Float,
    ForeignKey,
    ForeignKeyConstraint,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    func,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from service.storage.types import Json, UTCDateTime

#: Named constraints, so that batch migrations on SQLite can find them again.
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

VERSION_STATUSES = ("candidate", "active", "superseded", "rejected")
VERSION_SOURCES = ("import", "intrinsics", "recalibration")
EPISODE_STATUSES = ("recording", "analyzing", "ok", "flagged", "insufficient_data")
FRAME_STATUSES = ("queued", "processed", "sampled_out", "failed")
ALERT_STATES = ("firing", "resolved")
ALERT_SEVERITIES = ("info", "warning", "critical")
RUN_STATES = (
    "waiting_for_arm",
    "queued",
    "moving",
    "capturing",
    "solving",
    "validating",
    "succeeded",
    "failed",
    "interrupted",
)
#: States of a recalibration run that has not finished: at most one such run per rig.
#: ``waiting_for_arm``: an automatic run held until an operator arms the rig (migration 0007).
RUN_ACTIVE_STATES = ("waiting_for_arm", "queued", "moving", "capturing", "solving", "validating")
RUN_TRIGGERS = ("manual", "drift", "schedule")
JOB_STATES = ("queued", "running", "succeeded", "failed")


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Rig(Base):
    """A rig, synced from the configuration at start (``in_config`` false once removed)."""

    __tablename__ = "rigs"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    robot_adapter: Mapped[str] = mapped_column(String(16))
    in_config: Mapped[bool] = mapped_column(Boolean, default=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime())


class Camera(Base):
    __tablename__ = "cameras"
    __table_args__ = (CheckConstraint(_in("role", ("wrist", "fixed")), name="role"),)

    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"), primary_key=True)
    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    serial: Mapped[str] = mapped_column(String(128), default="")
    role: Mapped[str] = mapped_column(String(16))
    parent: Mapped[str] = mapped_column(String(64))
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    model: Mapped[str] = mapped_column(String(16))
    in_config: Mapped[bool] = mapped_column(Boolean, default=True)


class CalibrationVersion(Base):
    """An immutable calibration version; only ``status`` and its times change."""

    __tablename__ = "calibration_versions"
    __table_args__ = (
        CheckConstraint(_in("status", VERSION_STATUSES), name="status"),
        CheckConstraint(_in("source", VERSION_SOURCES), name="source"),
        # Exactly one active version per rig, held by the database itself.
        Index(
            "uq_calibration_versions_one_active",
            "rig_id",
            unique=True,
            sqlite_where=text("status = 'active'"),
            postgresql_where=text("status = 'active'"),
        ),
        Index("ix_calibration_versions_rig_created", "rig_id", "id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    source: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16), default="candidate")
    activated_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    superseded_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    parent_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibration_versions.id"), nullable=True
    )
    cameras: Mapped[list[dict[str, Any]]] = mapped_column(Json)
    tag_references: Mapped[list[dict[str, Any]]] = mapped_column(Json)
    validation: Mapped[dict[str, Any] | None] = mapped_column(Json, nullable=True)
    note: Mapped[str | None] = mapped_column(Text, nullable=True)


class Activation(Base):
    """Every activation (and rollback) in order: what ``active-at`` answers from.

    ``at_s`` is the service clock in Unix seconds, the time base Calwatch assumes robot time is in.
    """

    __tablename__ = "activations"
    __table_args__ = (Index("ix_activations_rig_at", "rig_id", "at_s"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    version_id: Mapped[int] = mapped_column(ForeignKey("calibration_versions.id"))
    previous_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibration_versions.id"), nullable=True
    )
    at_s: Mapped[float] = mapped_column(Float)
    at: Mapped[datetime] = mapped_column(UTCDateTime())


class Episode(Base):
    __tablename__ = "episodes"
    __table_args__ = (
        UniqueConstraint("rig_id", "episode_id"),
        CheckConstraint(_in("status", EPISODE_STATUSES), name="status"),
        Index("ix_episodes_rig_started", "rig_id", "started_at"),
    )

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    episode_id: Mapped[str] = mapped_column(String(128))
    started_at: Mapped[float] = mapped_column(Float)
    ended_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    status: Mapped[str] = mapped_column(String(24), default="recording")
    flagged: Mapped[bool] = mapped_column(Boolean, default=False)
    calibration_version_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibration_versions.id"), nullable=True
    )
    gate: Mapped[dict[str, Any] | None] = mapped_column(Json, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    ended_received_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    analyzed_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)


class Frame(Base):
    """The spool index: one row per acknowledged frame; the image lives at ``spool_path``."""

    __tablename__ = "frames"
    __table_args__ = (
        UniqueConstraint("rig_id", "frame_uid"),
        CheckConstraint(_in("status", FRAME_STATUSES), name="status"),
        ForeignKeyConstraint(
            ["rig_id", "camera_id"], ["cameras.rig_id", "cameras.id"], ondelete="CASCADE"
        ),
        Index("ix_frames_status", "status", "id"),
        Index("ix_frames_rig_camera_ts", "rig_id", "camera_id", "timestamp"),
        Index("ix_frames_episode", "episode_pk"),
        Index("ix_frames_received", "received_at"),  # retention's DELETE
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(String(64))
    camera_id: Mapped[str] = mapped_column(String(64))
    frame_uid: Mapped[str] = mapped_column(String(128))
    episode_pk: Mapped[int | None] = mapped_column(
        ForeignKey("episodes.pk", ondelete="SET NULL"), nullable=True
    )
    timestamp: Mapped[float] = mapped_column(Float)
    status: Mapped[str] = mapped_column(String(16))
    spool_path: Mapped[str | None] = mapped_column(Text, nullable=True)
    media_type: Mapped[str | None] = mapped_column(String(32), nullable=True)
    purpose: Mapped[str] = mapped_column(String(16), default="monitor")
    received_at: Mapped[datetime] = mapped_column(UTCDateTime())
    processed_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)


class Detection(Base):
    """What one frame showed: tags (ids, corners_px, T_cam_tag) and ChArUco corners, as JSON."""

    __tablename__ = "detections"
    __table_args__ = (
        Index("ix_detections_rig_camera_ts", "rig_id", "camera_id", "timestamp"),
        Index("ix_detections_episode", "episode_pk"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    frame_id: Mapped[int] = mapped_column(ForeignKey("frames.id", ondelete="CASCADE"), unique=True)
    rig_id: Mapped[str] = mapped_column(String(64))
    camera_id: Mapped[str] = mapped_column(String(64))
    episode_pk: Mapped[int | None] = mapped_column(
        ForeignKey("episodes.pk", ondelete="SET NULL"), nullable=True
    )
    timestamp: Mapped[float] = mapped_column(Float)
    data: Mapped[dict[str, Any]] = mapped_column(Json)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())


class RobotState(Base):
    """One FK sample: ``T_base_ee`` (and other links) at a robot-time ``timestamp``."""

    __tablename__ = "robot_states"
    __table_args__ = (
        Index("ix_robot_states_rig_ts", "rig_id", "timestamp"),
        Index("ix_robot_states_episode", "episode_pk"),
        Index("ix_robot_states_received", "received_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    episode_pk: Mapped[int | None] = mapped_column(
        ForeignKey("episodes.pk", ondelete="SET NULL"), nullable=True
    )
    timestamp: Mapped[float] = mapped_column(Float)
    T_base_ee: Mapped[list[list[float]]] = mapped_column(Json)
    links: Mapped[dict[str, Any] | None] = mapped_column(Json, nullable=True)
    #: when the service stored it (wall clock): retention goes by this, not by robot time
    received_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)


class Metric(Base):
    """One value of one monitor for one camera of one episode (API.md's metric object)."""

    __tablename__ = "metrics"
    __table_args__ = (
        Index("ix_metrics_rig_camera_kind", "rig_id", "camera_id", "kind", "id"),
        Index("ix_metrics_episode", "episode_pk"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    episode_pk: Mapped[int | None] = mapped_column(
        ForeignKey("episodes.pk", ondelete="CASCADE"), nullable=True
    )
    calibration_version_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibration_versions.id"), nullable=True
    )
    camera_id: Mapped[str] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(48))
    value: Mapped[float | None] = mapped_column(Float, nullable=True)
    unit: Mapped[str] = mapped_column(String(16))
    threshold: Mapped[float | None] = mapped_column(Float, nullable=True)
    flagged: Mapped[bool] = mapped_column(Boolean, default=False)
    n_samples: Mapped[int] = mapped_column(Integer, default=0)
    detail: Mapped[dict[str, Any]] = mapped_column(Json)
    timestamp: Mapped[float | None] = mapped_column(Float, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())


class Alert(Base):
    """One alert per (rig, camera, kind) fires until it resolves (held by a partial index)."""

    __tablename__ = "alerts"
    __table_args__ = (
        CheckConstraint(_in("state", ALERT_STATES), name="state"),
        CheckConstraint(_in("severity", ALERT_SEVERITIES), name="severity"),
        Index(
            "uq_alerts_one_firing",
            "rig_id",
            func.coalesce(text("camera_id"), text("''")),
            "kind",
            unique=True,
            sqlite_where=text("state = 'firing'"),
            postgresql_where=text("state = 'firing'"),
        ),
        Index("ix_alerts_state", "state", "rig_id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    camera_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    kind: Mapped[str] = mapped_column(String(48))
    state: Mapped[str] = mapped_column(String(16))
    severity: Mapped[str] = mapped_column(String(16))
    summary: Mapped[str] = mapped_column(Text)
    value: Mapped[float | None] = mapped_column(Float, nullable=True)
    threshold: Mapped[float | None] = mapped_column(Float, nullable=True)
    unit: Mapped[str | None] = mapped_column(String(16), nullable=True)
    episode_id: Mapped[str | None] = mapped_column(String(128), nullable=True)
    started_at: Mapped[datetime] = mapped_column(UTCDateTime())
    resolved_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    clear_episodes: Mapped[int] = mapped_column(Integer, default=0)
    acked_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    acked_by: Mapped[str | None] = mapped_column(String(128), nullable=True)
    detail: Mapped[dict[str, Any]] = mapped_column(Json)


class OutboxEvent(Base):
    """An alert state change waiting for (or done with) delivery to one sink.

    ``event_id`` is the ``webhook-id``: the same on every retry of this event.
    """

    __tablename__ = "alert_outbox"
    __table_args__ = (
        UniqueConstraint("event_id", "sink"),
        Index("ix_alert_outbox_due", "delivered_at", "disabled", "next_attempt_at"),
        Index("ix_alert_outbox_pending", "sink", "delivered_at", "disabled", "lane"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    event_id: Mapped[str] = mapped_column(String(64))
    alert_id: Mapped[int | None] = mapped_column(
        ForeignKey("alerts.id", ondelete="SET NULL"), nullable=True
    )
    sink: Mapped[str] = mapped_column(String(64))
    event_type: Mapped[str] = mapped_column(String(64))
    payload: Mapped[dict[str, Any]] = mapped_column(Json)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    next_attempt_at: Mapped[datetime] = mapped_column(UTCDateTime())
    last_attempt_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    last_status: Mapped[int | None] = mapped_column(Integer, nullable=True)
    last_error: Mapped[str | None] = mapped_column(Text, nullable=True)
    delivered_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    disabled: Mapped[bool] = mapped_column(Boolean, default=False)
    #: ``<rig>/<camera or empty>/<kind>``: events of one lane reach a sink in order (0006)
    lane: Mapped[str | None] = mapped_column(String(200), nullable=True)
    #: claimed by a delivery run until then (in flight); None when not claimed
    lease_until: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    #: the newer event of its lane that made this one moot (never sent; ``disabled`` too)
    superseded_by: Mapped[str | None] = mapped_column(String(64), nullable=True)


class AlertSink(Base):
    """Per-sink state that outlives one event: a 410 disables the sink until it is re-enabled."""

    __tablename__ = "alert_sinks"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    disabled_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    #: the last failed attempt to this sink (0006)
    last_error: Mapped[str | None] = mapped_column(Text, nullable=True)
    last_status: Mapped[int | None] = mapped_column(Integer, nullable=True)
    last_error_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    last_delivered_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)


class RecalibrationRun(Base):
    """A persisted recalibration state machine; the database allows one unfinished run per rig."""

    __tablename__ = "recalibration_runs"
    __table_args__ = (
        CheckConstraint(_in("state", RUN_STATES), name="state"),
        CheckConstraint(_in("trigger", RUN_TRIGGERS), name="trigger"),
        Index(
            "uq_recalibration_runs_one_running",
            "rig_id",
            unique=True,
            sqlite_where=text(_in("state", RUN_ACTIVE_STATES)),
            postgresql_where=text(_in("state", RUN_ACTIVE_STATES)),
        ),
        Index("ix_recalibration_runs_rig", "rig_id", "id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    reason: Mapped[str] = mapped_column(Text, default="")
    trigger: Mapped[str] = mapped_column(String(16))
    state: Mapped[str] = mapped_column(String(16))
    poses_done: Mapped[int] = mapped_column(Integer, default=0)
    poses_total: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    result_version_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibration_versions.id"), nullable=True
    )
    validation: Mapped[dict[str, Any] | None] = mapped_column(Json, nullable=True)
    error: Mapped[dict[str, Any] | None] = mapped_column(Json, nullable=True)
    detail: Mapped[dict[str, Any] | None] = mapped_column(Json, nullable=True)


class Job(Base):
    """An offline job (``kind: intrinsics`` for POST .../cameras/{cam}/intrinsics).

    ``input`` says what to work on (e.g. the spooled image paths), ``report`` what came out;
    a successful job names the candidate version it created.
    """

    __tablename__ = "jobs"
    __table_args__ = (
        CheckConstraint(_in("state", JOB_STATES), name="state"),
        Index("ix_jobs_rig", "rig_id", "id"),
        Index("ix_jobs_state", "state", "id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    camera_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    kind: Mapped[str] = mapped_column(String(32))
    state: Mapped[str] = mapped_column(String(16))
    input: Mapped[dict[str, Any]] = mapped_column(Json)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    result_version_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibration_versions.id"), nullable=True
    )
    report: Mapped[dict[str, Any] | None] = mapped_column(Json, nullable=True)
    error: Mapped[dict[str, Any] | None] = mapped_column(Json, nullable=True)


class EstablishedReferenceRow(Base):
    """A tag reference measured from a version's first analysed episode.

    Versions are immutable, so references the monitors establish live here, keyed by version;
    the API shows them in the version's ``tag_references`` beside those it was imported with.
    """

    __tablename__ = "established_references"
    __table_args__ = (
        Index(
            "uq_established_references_one",
            "version_id",
            "tag_id",
            func.coalesce(text("camera_id"), text("''")),
            unique=True,
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    version_id: Mapped[int] = mapped_column(
        ForeignKey("calibration_versions.id", ondelete="CASCADE")
    )
    rig_id: Mapped[str] = mapped_column(String(64))
    tag_id: Mapped[int] = mapped_column(Integer)
    camera_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    T_base_tag: Mapped[list[list[float]]] = mapped_column(Json)
    n_frames: Mapped[int] = mapped_column(Integer)
    episode_pk: Mapped[int | None] = mapped_column(
        ForeignKey("episodes.pk", ondelete="SET NULL"), nullable=True
    )
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
