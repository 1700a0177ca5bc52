"""drift episodes and policies

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12 19:41:05.592589
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0002'
down_revision: str | None = '0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('drift_episodes',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('mapping_id', sa.Integer(), nullable=False),
    sa.Column('status', sa.String(length=20), nullable=False),
    sa.Column('source', sa.String(length=20), nullable=False),
    sa.Column('kind', sa.String(length=20), nullable=False),
    sa.Column('policy', sa.String(length=20), nullable=False),
    sa.Column('detected_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('since_tuple_id', sa.Integer(), nullable=True),
    sa.Column('since_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('direction', sa.Integer(), nullable=False),
    sa.Column('statistic', sa.Double(), nullable=False),
    sa.Column('residuals', sa.Integer(), nullable=False),
    sa.Column('offset_s', sa.Double(), nullable=False),
    sa.Column('offset_x', sa.Double(), nullable=False),
    sa.Column('alarms', sa.Integer(), nullable=False),
    sa.Column('actions', sa.JSON(), nullable=False),
    sa.Column('old_before', sa.Integer(), nullable=True),
    sa.Column('old_weight', sa.Double(), nullable=False),
    sa.Column('escalated_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('reference_before_id', sa.Integer(), nullable=True),
    sa.Column('reference_after_id', sa.Integer(), nullable=True),
    sa.Column('resolved_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('resolution', sa.Text(), nullable=True),
    sa.Column('actor', sa.String(length=200), nullable=False),
    sa.ForeignKeyConstraint(['mapping_id'], ['mappings.id'], ),
    sa.PrimaryKeyConstraint('id')
    )
    with op.batch_alter_table('drift_episodes', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_drift_episodes_mapping_id'), ['mapping_id'], unique=False)

    with op.batch_alter_table('mappings', schema=None) as batch_op:
        # existing mappings keep the paper's behaviour ("none"); new ones default to "auto"
        batch_op.add_column(sa.Column('drift_policy', sa.String(length=20), nullable=False,
                                      server_default='none'))
        batch_op.add_column(sa.Column('drift_window', sa.Integer(), nullable=False,
                                      server_default='50'))
        batch_op.add_column(sa.Column('drift_window_age_s', sa.Double(), nullable=False,
                                      server_default='0'))
        batch_op.add_column(sa.Column('drift_half_life', sa.Double(), nullable=False,
                                      server_default='30'))
        batch_op.add_column(sa.Column('drift_monitor', sa.JSON(), nullable=False,
                                      server_default='{}'))
        batch_op.add_column(sa.Column('tuples_epoch', sa.Integer(), nullable=False,
                                      server_default='0'))



def downgrade() -> None:
    with op.batch_alter_table('mappings', schema=None) as batch_op:
        batch_op.drop_column('tuples_epoch')
        batch_op.drop_column('drift_monitor')
        batch_op.drop_column('drift_half_life')
        batch_op.drop_column('drift_window_age_s')
        batch_op.drop_column('drift_window')
        batch_op.drop_column('drift_policy')

    with op.batch_alter_table('drift_episodes', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_drift_episodes_mapping_id'))

    op.drop_table('drift_episodes')
