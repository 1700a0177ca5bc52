"""the signal's unit on every mapping

Revision ID: 0007
Revises: 0006
Create Date: 2027-02-20 10:00:00

- ``mappings.signal_unit``: the unit of the signal, its noise band, reference signal and
  readings (``N`` for a force sensor, ``V``, ``mm``…), up to 20 characters. Existing mappings:
  ``counts`` (what the default is for a new one, and what the paper's ADC readings are).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0007'
down_revision: str | None = '0006'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('mappings', schema=None) as batch_op:
        batch_op.add_column(sa.Column('signal_unit', sa.String(length=20), nullable=False,
                                      server_default='counts'))


def downgrade() -> None:
    with op.batch_alter_table('mappings', schema=None) as batch_op:
        batch_op.drop_column('signal_unit')
