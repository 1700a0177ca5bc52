"""cells and their sensors: tracked offsets applied to every mapping of a cell

Revision ID: 0005
Revises: 0004
Create Date: 2027-02-03 10:00:00

- ``mappings.cell``: the cell whose physical sensors the signal's channels name. A channel's
  tracked offset applies to every mapping of its cell that reads it, and to no other. Existing
  mappings are in the cell ``default`` (the task frame is not a cell: the experiment runs many
  cells with the frame ``conveyor`` on one service).
- ``sensors``: one row per (cell, channel) once reference readings were posted for it: the
  baseline (the reading at its reference pose at offset 0), the applied offset, the tracker's
  state (``method.offset.OffsetTracker``) and when it was last read.
- ``sensor_updates``: each reference reading, reset, undo or applied proposal of a sensor.
- ``mapping_references.offsets``: the applied offsets of the cell's sensors when a reference
  was recorded (existing references: none, ``{}``); ``attempts.offsets``, ``loops.offsets``:
  the offsets their readings were corrected by (existing rows: null, none were).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0005'
down_revision: str | None = '0004'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('mappings', schema=None) as batch_op:
        batch_op.add_column(sa.Column('cell', sa.String(length=200), nullable=False,
                                      server_default='default'))
        batch_op.create_index('ix_mappings_cell', ['cell'], unique=False)
    with op.batch_alter_table('mapping_references', schema=None) as batch_op:
        batch_op.add_column(sa.Column('offsets', sa.JSON(), nullable=False, server_default='{}'))
    with op.batch_alter_table('attempts', schema=None) as batch_op:
        batch_op.add_column(sa.Column('offsets', sa.JSON(), nullable=True))
    with op.batch_alter_table('loops', schema=None) as batch_op:
        batch_op.add_column(sa.Column('offsets', sa.JSON(), nullable=True))

    op.create_table(
        'sensors',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('cell', sa.String(length=200), nullable=False),
        sa.Column('channel', sa.String(length=64), nullable=False),
        sa.Column('baseline', sa.Double(), nullable=False),
        sa.Column('offset', sa.Double(), nullable=False),
        sa.Column('tracker', sa.JSON(), nullable=False),
        sa.Column('noise_sigma', sa.Double(), nullable=True),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('last_reading_at', sa.DateTime(timezone=True),
                  nullable=True),
        sa.Column('actor', sa.String(length=200), nullable=False),
        sa.Column('version', sa.Integer(), nullable=False),
        sa.PrimaryKeyConstraint('id'),
        sa.UniqueConstraint('cell', 'channel', name='uq_sensors_cell_channel'),
    )
    op.create_table(
        'sensor_updates',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('sensor_id', sa.Integer(), nullable=False),
        sa.Column('at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('kind', sa.String(length=20), nullable=False),
        sa.Column('mapping_id', sa.Integer(), nullable=True),
        sa.Column('reading', sa.Double(), nullable=True),
        sa.Column('readings_used', sa.Integer(), nullable=False),
        sa.Column('observation', sa.Double(), nullable=True),
        sa.Column('variance', sa.Double(), nullable=True),
        sa.Column('z', sa.Double(), nullable=True),
        sa.Column('weight', sa.Double(), nullable=True),
        sa.Column('outlier', sa.Boolean(), nullable=False),
        sa.Column('step', sa.Boolean(), nullable=False),
        sa.Column('estimate', sa.Double(), nullable=False),
        sa.Column('estimate_sigma', sa.Double(), nullable=False),
        sa.Column('applied_before', sa.Double(), nullable=False),
        sa.Column('applied', sa.Double(), nullable=False),
        sa.Column('capped', sa.Boolean(), nullable=False),
        sa.Column('state_before', sa.JSON(), nullable=True),
        sa.Column('note', sa.Text(), nullable=False),
        sa.Column('actor', sa.String(length=200), nullable=False),
        sa.ForeignKeyConstraint(['sensor_id'], ['sensors.id']),
        sa.PrimaryKeyConstraint('id'),
    )
    with op.batch_alter_table('sensor_updates', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_sensor_updates_sensor_id'), ['sensor_id'],
                              unique=False)


def downgrade() -> None:
    with op.batch_alter_table('sensor_updates', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_sensor_updates_sensor_id'))
    op.drop_table('sensor_updates')
    op.drop_table('sensors')
    with op.batch_alter_table('loops', schema=None) as batch_op:
        batch_op.drop_column('offsets')
    with op.batch_alter_table('attempts', schema=None) as batch_op:
        batch_op.drop_column('offsets')
    with op.batch_alter_table('mapping_references', schema=None) as batch_op:
        batch_op.drop_column('offsets')
    with op.batch_alter_table('mappings', schema=None) as batch_op:
        batch_op.drop_index('ix_mappings_cell')
        batch_op.drop_column('cell')
