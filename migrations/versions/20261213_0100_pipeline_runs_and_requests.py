"""pipeline: processing requests (with leases), analysis runs, windows, summaries, alignments

Revision ID: 0100
Revises: 0001
Create Date: 2026-12-13
"""
from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = '0100'
down_revision: str | None = '0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('processing_requests',
    sa.Column('session_id', sa.Uuid(), nullable=False),
    sa.Column('reason', sa.Enum('upload', 'reprocess', 'recovery', name='request_reason', native_enum=False, create_constraint=True), nullable=False),
    sa.Column('requested_by_id', sa.Uuid(), nullable=True),
    sa.Column('parameters', sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql'), nullable=True),
    sa.Column('state', sa.Enum('pending', 'running', 'done', 'failed', name='request_state', native_enum=False, create_constraint=True), nullable=False),
    sa.Column('enqueued_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('lease_owner', sa.String(length=200), nullable=True),
    sa.Column('lease_expires_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('heartbeat_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('claims', sa.Integer(), nullable=False),
    sa.Column('interruptions', sa.Integer(), nullable=False),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('id', sa.Uuid(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), server_default=sa.text('CURRENT_TIMESTAMP'), nullable=False),
    sa.Column('updated_at', sa.DateTime(timezone=True), server_default=sa.text('CURRENT_TIMESTAMP'), nullable=False),
    sa.ForeignKeyConstraint(['session_id'], ['sessions.id'], name=op.f('fk_processing_requests_session_id_sessions'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_processing_requests'))
    )
    with op.batch_alter_table('processing_requests', schema=None) as batch_op:
        batch_op.create_index('ix_processing_requests_session_id_state', ['session_id', 'state'], unique=False)
        batch_op.create_index('ix_processing_requests_state_enqueued_at', ['state', 'enqueued_at'], unique=False)

    op.create_table('analysis_runs',
    sa.Column('session_id', sa.Uuid(), nullable=False),
    sa.Column('request_id', sa.Uuid(), nullable=False),
    sa.Column('run_number', sa.Integer(), nullable=False),
    sa.Column('bundle_sha256', sa.String(length=64), nullable=False),
    sa.Column('algorithm_version', sa.String(length=64), nullable=False),
    sa.Column('parameters', sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql'), nullable=False),
    sa.Column('timings_s', sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql'), nullable=False),
    sa.Column('report', sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql'), nullable=False),
    sa.Column('worker', sa.String(length=200), nullable=True),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('id', sa.Uuid(), nullable=False),
    sa.ForeignKeyConstraint(['request_id'], ['processing_requests.id'], name=op.f('fk_analysis_runs_request_id_processing_requests'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['session_id'], ['sessions.id'], name=op.f('fk_analysis_runs_session_id_sessions'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_analysis_runs')),
    sa.UniqueConstraint('request_id', name='uq_analysis_runs_request_id'),
    sa.UniqueConstraint('session_id', 'bundle_sha256', 'algorithm_version', 'request_id', name='uq_analysis_runs_delivery'),
    sa.UniqueConstraint('session_id', 'run_number', name='uq_analysis_runs_session_run')
    )
    with op.batch_alter_table('analysis_runs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_analysis_runs_session_id'), ['session_id'], unique=False)

    op.create_table('analysis_alignments',
    sa.Column('run_id', sa.Uuid(), nullable=False),
    sa.Column('offset_s', sa.Float(), nullable=False),
    sa.Column('ncc_peak', sa.Float(), nullable=False),
    sa.Column('drift_ppm', sa.Float(), nullable=True),
    sa.Column('reference', sa.String(length=16), nullable=False),
    sa.Column('lag_s', sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql'), nullable=False),
    sa.Column('ncc', sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql'), nullable=False),
    sa.ForeignKeyConstraint(['run_id'], ['analysis_runs.id'], name=op.f('fk_analysis_alignments_run_id_analysis_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('run_id', name=op.f('pk_analysis_alignments'))
    )
    op.create_table('analysis_windows',
    sa.Column('id', sa.BigInteger().with_variant(sa.Integer(), 'sqlite'), nullable=False),
    sa.Column('run_id', sa.Uuid(), nullable=False),
    sa.Column('method', sa.String(length=16), nullable=False),
    sa.Column('window_index', sa.Integer(), nullable=False),
    sa.Column('start_s', sa.Float(), nullable=False),
    sa.Column('duration_s', sa.Float(), nullable=False),
    sa.Column('dominant_frequency_hz', sa.Float(), nullable=True),
    sa.Column('burg_frequency_hz', sa.Float(), nullable=True),
    sa.Column('lsq_frequency_hz', sa.Float(), nullable=True),
    sa.Column('amplitude_mm', sa.Float(), nullable=True),
    sa.Column('rms_mm', sa.Float(), nullable=True),
    sa.Column('peak_to_peak_mm', sa.Float(), nullable=True),
    sa.Column('usable', sa.Boolean(), nullable=False),
    sa.Column('quality', sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql'), nullable=False),
    sa.Column('psd', sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql'), nullable=True),
    sa.ForeignKeyConstraint(['run_id'], ['analysis_runs.id'], name=op.f('fk_analysis_windows_run_id_analysis_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_analysis_windows')),
    sa.UniqueConstraint('run_id', 'method', 'window_index', name='uq_analysis_windows_run_method_index')
    )
    op.create_table('session_summaries',
    sa.Column('id', sa.BigInteger().with_variant(sa.Integer(), 'sqlite'), nullable=False),
    sa.Column('run_id', sa.Uuid(), nullable=False),
    sa.Column('session_id', sa.Uuid(), nullable=False),
    sa.Column('patient_id', sa.Uuid(), nullable=False),
    sa.Column('limb', sa.String(length=32), nullable=False),
    sa.Column('method', sa.String(length=16), nullable=False),
    sa.Column('acquired_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('current', sa.Boolean(), nullable=False),
    sa.Column('dominant_frequency_hz', sa.Float(), nullable=True),
    sa.Column('amplitude_mm', sa.Float(), nullable=True),
    sa.Column('rms_mm', sa.Float(), nullable=True),
    sa.Column('peak_to_peak_mm', sa.Float(), nullable=True),
    sa.Column('n_windows', sa.Integer(), nullable=False),
    sa.Column('n_windows_total', sa.Integer(), nullable=False),
    sa.Column('frequency_iqr_hz', sa.Float(), nullable=True),
    sa.Column('amplitude_iqr_mm', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['patient_id'], ['patients.id'], name=op.f('fk_session_summaries_patient_id_patients'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['run_id'], ['analysis_runs.id'], name=op.f('fk_session_summaries_run_id_analysis_runs'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['session_id'], ['sessions.id'], name=op.f('fk_session_summaries_session_id_sessions'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_session_summaries')),
    sa.UniqueConstraint('run_id', 'method', name='uq_session_summaries_run_method')
    )
    with op.batch_alter_table('session_summaries', schema=None) as batch_op:
        batch_op.create_index('ix_session_summaries_history', ['patient_id', 'limb', 'method', 'acquired_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_session_summaries_session_id'), ['session_id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('session_summaries', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_session_summaries_session_id'))
        batch_op.drop_index('ix_session_summaries_history')

    op.drop_table('session_summaries')
    op.drop_table('analysis_windows')
    op.drop_table('analysis_alignments')
    with op.batch_alter_table('analysis_runs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_analysis_runs_session_id'))

    op.drop_table('analysis_runs')
    with op.batch_alter_table('processing_requests', schema=None) as batch_op:
        batch_op.drop_index('ix_processing_requests_state_enqueued_at')
        batch_op.drop_index('ix_processing_requests_session_id_state')

    op.drop_table('processing_requests')
