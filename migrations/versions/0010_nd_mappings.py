"""mappings of several coordinates (issue 15)

Revision ID: 0010
Revises: 0009
Create Date: 2027-04-01 10:00:00

New tables only; the 1-D tables and their rows are left as they are:

- ``nd_mappings``: n coordinates and m >= n signals (JSON lists of their settings), the
  initial Jacobian (m x n), the reference (pose and signal vector), revision, loop counter.
- ``nd_tuples``: ``(x ∈ Rⁿ, s ∈ Rᵐ)`` as JSON lists, with source, loop, active, actor.
- ``nd_loops`` and ``nd_loop_steps``: Broyden corrective loops (the state as
  ``NdLoopState.to_dict``), each step's correction, signal vector and move.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0010'
down_revision: str | None = '0009'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        'nd_mappings',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('name', sa.String(length=200), nullable=False),
        sa.Column('description', sa.Text(), nullable=False),
        sa.Column('task_frame', sa.String(length=200), nullable=False),
        sa.Column('cell', sa.String(length=200), nullable=False),
        sa.Column('coordinates', sa.JSON(), nullable=False),
        sa.Column('signals', sa.JSON(), nullable=False),
        sa.Column('initial_jacobian', sa.JSON(), nullable=False),
        sa.Column('motion_alters_signal', sa.Boolean(), nullable=False),
        sa.Column('max_loop_steps', sa.Integer(), nullable=False),
        sa.Column('reference', sa.JSON(), nullable=True),
        sa.Column('revision', sa.Integer(), nullable=False),
        sa.Column('loops_started', sa.Integer(), nullable=False),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('deleted_at', sa.DateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint('id'),
    )
    op.create_index('ix_nd_mappings_name', 'nd_mappings', ['name'])
    op.create_table(
        'nd_loops',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('mapping_id', sa.Integer(), nullable=False),
        sa.Column('number', sa.Integer(), nullable=False),
        sa.Column('status', sa.String(length=20), nullable=False),
        sa.Column('reason', sa.String(length=60), nullable=True),
        sa.Column('message', sa.Text(), nullable=True),
        sa.Column('state', sa.JSON(), nullable=False),
        sa.Column('config', sa.JSON(), nullable=False),
        sa.Column('moves', sa.Integer(), nullable=False),
        sa.Column('next_move', sa.JSON(), nullable=True),
        sa.Column('unwinding', sa.JSON(), nullable=True),
        sa.Column('actor', sa.String(length=200), nullable=False),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
        sa.Column('version', sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(['mapping_id'], ['nd_mappings.id']),
        sa.PrimaryKeyConstraint('id'),
        sa.UniqueConstraint('mapping_id', 'number', name='uq_nd_loops_mapping_number'),
    )
    op.create_index('ix_nd_loops_mapping_id', 'nd_loops', ['mapping_id'])
    op.create_table(
        'nd_loop_steps',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('loop_id', sa.Integer(), nullable=False),
        sa.Column('k', sa.Integer(), nullable=False),
        sa.Column('correction', sa.JSON(), nullable=False),
        sa.Column('signal', sa.JSON(), nullable=False),
        sa.Column('readings', sa.JSON(), nullable=False),
        sa.Column('readings_used', sa.Integer(), nullable=False),
        sa.Column('move', sa.JSON(), nullable=True),
        sa.Column('method', sa.String(length=40), nullable=True),
        sa.Column('at', sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(['loop_id'], ['nd_loops.id']),
        sa.PrimaryKeyConstraint('id'),
        sa.UniqueConstraint('loop_id', 'k', name='uq_nd_loop_steps_loop_k'),
    )
    op.create_index('ix_nd_loop_steps_loop_id', 'nd_loop_steps', ['loop_id'])
    op.create_table(
        'nd_tuples',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('mapping_id', sa.Integer(), nullable=False),
        sa.Column('x', sa.JSON(), nullable=False),
        sa.Column('s', sa.JSON(), nullable=False),
        sa.Column('source', sa.String(length=40), nullable=False),
        sa.Column('loop_id', sa.Integer(), nullable=True),
        sa.Column('note', sa.Text(), nullable=False),
        sa.Column('active', sa.Boolean(), nullable=False),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('actor', sa.String(length=200), nullable=False),
        sa.ForeignKeyConstraint(['loop_id'], ['nd_loops.id']),
        sa.ForeignKeyConstraint(['mapping_id'], ['nd_mappings.id']),
        sa.PrimaryKeyConstraint('id'),
    )
    op.create_index('ix_nd_tuples_mapping_active', 'nd_tuples', ['mapping_id', 'active'])


def downgrade() -> None:
    op.drop_index('ix_nd_tuples_mapping_active', table_name='nd_tuples')
    op.drop_table('nd_tuples')
    op.drop_index('ix_nd_loop_steps_loop_id', table_name='nd_loop_steps')
    op.drop_table('nd_loop_steps')
    op.drop_index('ix_nd_loops_mapping_id', table_name='nd_loops')
    op.drop_table('nd_loops')
    op.drop_index('ix_nd_mappings_name', table_name='nd_mappings')
    op.drop_table('nd_mappings')
