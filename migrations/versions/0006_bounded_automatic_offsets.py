"""automatic offsets bounded in all, not per step: what a person last decided is stored

Revision ID: 0006
Revises: 0005
Create Date: 2027-02-10 10:00:00

- ``sensors.decided_offset``: the offset a person last set (a reset) or accepted (a proposal
  applied). By itself ChangeCal keeps a sensor's applied offset within ``drift_auto_max_bands``
  noise bands of it; beyond, an operator decides. Existing sensors: 0, their baseline (no person
  decided otherwise). An applied offset already beyond the bound is not moved back by the
  migration, and never moved further out by ChangeCal.
- ``mapping_references.auto_offset``: null for a reference a person recorded or accepted; for
  one ChangeCal made by itself, how far it has moved s_ref by itself in all since the last
  reference a person recorded or accepted. Existing references: null (taken as the person's).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0006'
down_revision: str | None = '0005'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('sensors', schema=None) as batch_op:
        batch_op.add_column(sa.Column('decided_offset', sa.Double(), nullable=False,
                                      server_default='0'))
    with op.batch_alter_table('mapping_references', schema=None) as batch_op:
        batch_op.add_column(sa.Column('auto_offset', sa.Double(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('mapping_references', schema=None) as batch_op:
        batch_op.drop_column('auto_offset')
    with op.batch_alter_table('sensors', schema=None) as batch_op:
        batch_op.drop_column('decided_offset')
