"""initial schema: rigs, calibrations, episodes, frames, detections, robot states, metrics, alerts, outbox, recalibration runs

Revision ID: 0001
Revises:
Create Date: 2026-12-13 17:23:23.401754
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = '0001'
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: JSON on SQLite, JSONB on PostgreSQL (as service.storage.types.Json).
JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table('alert_sinks',
    sa.Column('name', sa.String(length=64), nullable=False),
    sa.Column('disabled_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('reason', sa.Text(), nullable=True),
    sa.PrimaryKeyConstraint('name', name=op.f('pk_alert_sinks'))
    )
    op.create_table('rigs',
    sa.Column('id', sa.String(length=64), nullable=False),
    sa.Column('robot_adapter', sa.String(length=16), nullable=False),
    sa.Column('in_config', sa.Boolean(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_rigs'))
    )
    op.create_table('alerts',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('camera_id', sa.String(length=64), nullable=True),
    sa.Column('kind', sa.String(length=48), nullable=False),
    sa.Column('state', sa.String(length=16), nullable=False),
    sa.Column('severity', sa.String(length=16), nullable=False),
    sa.Column('summary', sa.Text(), nullable=False),
    sa.Column('value', sa.Float(), nullable=True),
    sa.Column('threshold', sa.Float(), nullable=True),
    sa.Column('unit', sa.String(length=16), nullable=True),
    sa.Column('episode_id', sa.String(length=128), nullable=True),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('resolved_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('clear_episodes', sa.Integer(), nullable=False),
    sa.Column('acked_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('acked_by', sa.String(length=128), nullable=True),
    sa.Column('detail', JSON, nullable=False),
    sa.CheckConstraint("severity IN ('info', 'warning', 'critical')", name=op.f('ck_alerts_severity')),
    sa.CheckConstraint("state IN ('firing', 'resolved')", name=op.f('ck_alerts_state')),
    sa.ForeignKeyConstraint(['rig_id'], ['rigs.id'], name=op.f('fk_alerts_rig_id_rigs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_alerts'))
    )
    with op.batch_alter_table('alerts', schema=None) as batch_op:
        batch_op.create_index('ix_alerts_state', ['state', 'rig_id'], unique=False)
    # One firing alert per (rig, camera, kind); a rig-wide alert has camera_id NULL.
    op.create_index(
        'uq_alerts_one_firing',
        'alerts',
        ['rig_id', sa.text("coalesce(camera_id, '')"), 'kind'],
        unique=True,
        sqlite_where=sa.text("state = 'firing'"),
        postgresql_where=sa.text("state = 'firing'"),
    )

    op.create_table('calibration_versions',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('source', sa.String(length=16), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('activated_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('superseded_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('parent_id', sa.Integer(), nullable=True),
    sa.Column('cameras', JSON, nullable=False),
    sa.Column('tag_references', JSON, nullable=False),
    sa.Column('validation', JSON, nullable=True),
    sa.Column('note', sa.Text(), nullable=True),
    sa.CheckConstraint("source IN ('import', 'intrinsics', 'recalibration')", name=op.f('ck_calibration_versions_source')),
    sa.CheckConstraint("status IN ('candidate', 'active', 'superseded', 'rejected')", name=op.f('ck_calibration_versions_status')),
    sa.ForeignKeyConstraint(['parent_id'], ['calibration_versions.id'], name=op.f('fk_calibration_versions_parent_id_calibration_versions')),
    sa.ForeignKeyConstraint(['rig_id'], ['rigs.id'], name=op.f('fk_calibration_versions_rig_id_rigs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_calibration_versions'))
    )
    with op.batch_alter_table('calibration_versions', schema=None) as batch_op:
        batch_op.create_index('ix_calibration_versions_rig_created', ['rig_id', 'id'], unique=False)
        batch_op.create_index('uq_calibration_versions_one_active', ['rig_id'], unique=True, sqlite_where=sa.text("status = 'active'"), postgresql_where=sa.text("status = 'active'"))

    op.create_table('cameras',
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('id', sa.String(length=64), nullable=False),
    sa.Column('serial', sa.String(length=128), nullable=False),
    sa.Column('role', sa.String(length=16), nullable=False),
    sa.Column('parent', sa.String(length=64), nullable=False),
    sa.Column('width', sa.Integer(), nullable=False),
    sa.Column('height', sa.Integer(), nullable=False),
    sa.Column('model', sa.String(length=16), nullable=False),
    sa.Column('in_config', sa.Boolean(), nullable=False),
    sa.CheckConstraint("role IN ('wrist', 'fixed')", name=op.f('ck_cameras_role')),
    sa.ForeignKeyConstraint(['rig_id'], ['rigs.id'], name=op.f('fk_cameras_rig_id_rigs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('rig_id', 'id', name=op.f('pk_cameras'))
    )
    op.create_table('activations',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('version_id', sa.Integer(), nullable=False),
    sa.Column('previous_id', sa.Integer(), nullable=True),
    sa.Column('at_s', sa.Float(), nullable=False),
    sa.Column('at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['previous_id'], ['calibration_versions.id'], name=op.f('fk_activations_previous_id_calibration_versions')),
    sa.ForeignKeyConstraint(['rig_id'], ['rigs.id'], name=op.f('fk_activations_rig_id_rigs'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['version_id'], ['calibration_versions.id'], name=op.f('fk_activations_version_id_calibration_versions')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_activations'))
    )
    with op.batch_alter_table('activations', schema=None) as batch_op:
        batch_op.create_index('ix_activations_rig_at', ['rig_id', 'at_s'], unique=False)

    op.create_table('alert_outbox',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('event_id', sa.String(length=64), nullable=False),
    sa.Column('alert_id', sa.Integer(), nullable=True),
    sa.Column('sink', sa.String(length=64), nullable=False),
    sa.Column('event_type', sa.String(length=64), nullable=False),
    sa.Column('payload', JSON, nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('next_attempt_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('last_attempt_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('last_status', sa.Integer(), nullable=True),
    sa.Column('last_error', sa.Text(), nullable=True),
    sa.Column('delivered_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('disabled', sa.Boolean(), nullable=False),
    sa.ForeignKeyConstraint(['alert_id'], ['alerts.id'], name=op.f('fk_alert_outbox_alert_id_alerts'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_alert_outbox')),
    sa.UniqueConstraint('event_id', 'sink', name=op.f('uq_alert_outbox_event_id_sink'))
    )
    with op.batch_alter_table('alert_outbox', schema=None) as batch_op:
        batch_op.create_index('ix_alert_outbox_due', ['delivered_at', 'disabled', 'next_attempt_at'], unique=False)

    op.create_table('episodes',
    sa.Column('pk', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('episode_id', sa.String(length=128), nullable=False),
    sa.Column('started_at', sa.Float(), nullable=False),
    sa.Column('ended_at', sa.Float(), nullable=True),
    sa.Column('status', sa.String(length=24), nullable=False),
    sa.Column('flagged', sa.Boolean(), nullable=False),
    sa.Column('calibration_version_id', sa.Integer(), nullable=True),
    sa.Column('gate', JSON, nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('ended_received_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('analyzed_at', sa.DateTime(timezone=True), nullable=True),
    sa.CheckConstraint("status IN ('recording', 'analyzing', 'ok', 'flagged', 'insufficient_data')", name=op.f('ck_episodes_status')),
    sa.ForeignKeyConstraint(['calibration_version_id'], ['calibration_versions.id'], name=op.f('fk_episodes_calibration_version_id_calibration_versions')),
    sa.ForeignKeyConstraint(['rig_id'], ['rigs.id'], name=op.f('fk_episodes_rig_id_rigs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('pk', name=op.f('pk_episodes')),
    sa.UniqueConstraint('rig_id', 'episode_id', name=op.f('uq_episodes_rig_id_episode_id'))
    )
    with op.batch_alter_table('episodes', schema=None) as batch_op:
        batch_op.create_index('ix_episodes_rig_started', ['rig_id', 'started_at'], unique=False)

    op.create_table('recalibration_runs',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('reason', sa.Text(), nullable=False),
    sa.Column('trigger', sa.String(length=16), nullable=False),
    sa.Column('state', sa.String(length=16), nullable=False),
    sa.Column('poses_done', sa.Integer(), nullable=False),
    sa.Column('poses_total', sa.Integer(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('heartbeat_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('result_version_id', sa.Integer(), nullable=True),
    sa.Column('validation', JSON, nullable=True),
    sa.Column('error', JSON, nullable=True),
    sa.Column('detail', JSON, nullable=True),
    sa.CheckConstraint("state IN ('queued', 'moving', 'capturing', 'solving', 'validating', 'succeeded', 'failed', 'interrupted')", name=op.f('ck_recalibration_runs_state')),
    sa.CheckConstraint("trigger IN ('manual', 'drift', 'schedule')", name=op.f('ck_recalibration_runs_trigger')),
    sa.ForeignKeyConstraint(['result_version_id'], ['calibration_versions.id'], name=op.f('fk_recalibration_runs_result_version_id_calibration_versions')),
    sa.ForeignKeyConstraint(['rig_id'], ['rigs.id'], name=op.f('fk_recalibration_runs_rig_id_rigs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_recalibration_runs'))
    )
    with op.batch_alter_table('recalibration_runs', schema=None) as batch_op:
        batch_op.create_index('ix_recalibration_runs_rig', ['rig_id', 'id'], unique=False)
        batch_op.create_index('uq_recalibration_runs_one_running', ['rig_id'], unique=True, sqlite_where=sa.text("state IN ('queued', 'moving', 'capturing', 'solving', 'validating')"), postgresql_where=sa.text("state IN ('queued', 'moving', 'capturing', 'solving', 'validating')"))

    op.create_table('frames',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('camera_id', sa.String(length=64), nullable=False),
    sa.Column('frame_uid', sa.String(length=128), nullable=False),
    sa.Column('episode_pk', sa.Integer(), nullable=True),
    sa.Column('timestamp', sa.Float(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('spool_path', sa.Text(), nullable=True),
    sa.Column('media_type', sa.String(length=32), nullable=True),
    sa.Column('purpose', sa.String(length=16), nullable=False),
    sa.Column('received_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('processed_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('error', sa.Text(), nullable=True),
    sa.CheckConstraint("status IN ('queued', 'processed', 'sampled_out', 'failed')", name=op.f('ck_frames_status')),
    sa.ForeignKeyConstraint(['episode_pk'], ['episodes.pk'], name=op.f('fk_frames_episode_pk_episodes'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['rig_id', 'camera_id'], ['cameras.rig_id', 'cameras.id'], name=op.f('fk_frames_rig_id_cameras'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_frames')),
    sa.UniqueConstraint('rig_id', 'frame_uid', name=op.f('uq_frames_rig_id_frame_uid'))
    )
    with op.batch_alter_table('frames', schema=None) as batch_op:
        batch_op.create_index('ix_frames_episode', ['episode_pk'], unique=False)
        batch_op.create_index('ix_frames_rig_camera_ts', ['rig_id', 'camera_id', 'timestamp'], unique=False)
        batch_op.create_index('ix_frames_status', ['status', 'id'], unique=False)

    op.create_table('metrics',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('episode_pk', sa.Integer(), nullable=True),
    sa.Column('calibration_version_id', sa.Integer(), nullable=True),
    sa.Column('camera_id', sa.String(length=64), nullable=False),
    sa.Column('kind', sa.String(length=48), nullable=False),
    sa.Column('value', sa.Float(), nullable=True),
    sa.Column('unit', sa.String(length=16), nullable=False),
    sa.Column('threshold', sa.Float(), nullable=True),
    sa.Column('flagged', sa.Boolean(), nullable=False),
    sa.Column('n_samples', sa.Integer(), nullable=False),
    sa.Column('detail', JSON, nullable=False),
    sa.Column('timestamp', sa.Float(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['calibration_version_id'], ['calibration_versions.id'], name=op.f('fk_metrics_calibration_version_id_calibration_versions')),
    sa.ForeignKeyConstraint(['episode_pk'], ['episodes.pk'], name=op.f('fk_metrics_episode_pk_episodes'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['rig_id'], ['rigs.id'], name=op.f('fk_metrics_rig_id_rigs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_metrics'))
    )
    with op.batch_alter_table('metrics', schema=None) as batch_op:
        batch_op.create_index('ix_metrics_episode', ['episode_pk'], unique=False)
        batch_op.create_index('ix_metrics_rig_camera_kind', ['rig_id', 'camera_id', 'kind', 'id'], unique=False)

    op.create_table('robot_states',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('episode_pk', sa.Integer(), nullable=True),
    sa.Column('timestamp', sa.Float(), nullable=False),
    sa.Column('T_base_ee', JSON, nullable=False),
    sa.Column('links', JSON, nullable=True),
    sa.ForeignKeyConstraint(['episode_pk'], ['episodes.pk'], name=op.f('fk_robot_states_episode_pk_episodes'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['rig_id'], ['rigs.id'], name=op.f('fk_robot_states_rig_id_rigs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_robot_states'))
    )
    with op.batch_alter_table('robot_states', schema=None) as batch_op:
        batch_op.create_index('ix_robot_states_episode', ['episode_pk'], unique=False)
        batch_op.create_index('ix_robot_states_rig_ts', ['rig_id', 'timestamp'], unique=False)

    op.create_table('detections',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('frame_id', sa.Integer(), nullable=False),
    sa.Column('rig_id', sa.String(length=64), nullable=False),
    sa.Column('camera_id', sa.String(length=64), nullable=False),
    sa.Column('episode_pk', sa.Integer(), nullable=True),
    sa.Column('timestamp', sa.Float(), nullable=False),
    sa.Column('data', JSON, nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['episode_pk'], ['episodes.pk'], name=op.f('fk_detections_episode_pk_episodes'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['frame_id'], ['frames.id'], name=op.f('fk_detections_frame_id_frames'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_detections')),
    sa.UniqueConstraint('frame_id', name=op.f('uq_detections_frame_id'))
    )
    with op.batch_alter_table('detections', schema=None) as batch_op:
        batch_op.create_index('ix_detections_episode', ['episode_pk'], unique=False)
        batch_op.create_index('ix_detections_rig_camera_ts', ['rig_id', 'camera_id', 'timestamp'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('detections', schema=None) as batch_op:
        batch_op.drop_index('ix_detections_rig_camera_ts')
        batch_op.drop_index('ix_detections_episode')

    op.drop_table('detections')
    with op.batch_alter_table('robot_states', schema=None) as batch_op:
        batch_op.drop_index('ix_robot_states_rig_ts')
        batch_op.drop_index('ix_robot_states_episode')

    op.drop_table('robot_states')
    with op.batch_alter_table('metrics', schema=None) as batch_op:
        batch_op.drop_index('ix_metrics_rig_camera_kind')
        batch_op.drop_index('ix_metrics_episode')

    op.drop_table('metrics')
    with op.batch_alter_table('frames', schema=None) as batch_op:
        batch_op.drop_index('ix_frames_status')
        batch_op.drop_index('ix_frames_rig_camera_ts')
        batch_op.drop_index('ix_frames_episode')

    op.drop_table('frames')
    with op.batch_alter_table('recalibration_runs', schema=None) as batch_op:
        batch_op.drop_index('uq_recalibration_runs_one_running', sqlite_where=sa.text("state IN ('queued', 'moving', 'capturing', 'solving', 'validating')"), postgresql_where=sa.text("state IN ('queued', 'moving', 'capturing', 'solving', 'validating')"))
        batch_op.drop_index('ix_recalibration_runs_rig')

    op.drop_table('recalibration_runs')
    with op.batch_alter_table('episodes', schema=None) as batch_op:
        batch_op.drop_index('ix_episodes_rig_started')

    op.drop_table('episodes')
    with op.batch_alter_table('alert_outbox', schema=None) as batch_op:
        batch_op.drop_index('ix_alert_outbox_due')

    op.drop_table('alert_outbox')
    with op.batch_alter_table('activations', schema=None) as batch_op:
        batch_op.drop_index('ix_activations_rig_at')

    op.drop_table('activations')
    op.drop_table('cameras')
    with op.batch_alter_table('calibration_versions', schema=None) as batch_op:
        batch_op.drop_index('uq_calibration_versions_one_active', sqlite_where=sa.text("status = 'active'"), postgresql_where=sa.text("status = 'active'"))
        batch_op.drop_index('ix_calibration_versions_rig_created')

    op.drop_table('calibration_versions')
    with op.batch_alter_table('alerts', schema=None) as batch_op:
        batch_op.drop_index('ix_alerts_state')

    op.drop_index('uq_alerts_one_firing', table_name='alerts')
    op.drop_table('alerts')
    op.drop_table('rigs')
    op.drop_table('alert_sinks')
