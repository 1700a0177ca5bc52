"""attempts and corrective loops numbered within their mapping

Revision ID: 0008
Revises: 0007
Create Date: 2027-03-01 10:00:00

- ``attempts.number`` and ``loops.number``: 1, 2, … within the mapping, for people (the API
  still addresses them by ``id``; a new mapping's first step used to read "attempt #318").
  Existing rows are numbered in the order they were made (by id), per mapping.
- ``mappings.attempts_started`` and ``mappings.loops_started``: the counters the numbers are
  taken from (an UPDATE of the mapping's row, so two starts at once never share a number).
- unique ``(mapping_id, number)`` on both tables.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0008'
down_revision: str | None = '0007'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

TABLES = (("attempts", "attempts_started"), ("loops", "loops_started"))


def upgrade() -> None:
    with op.batch_alter_table('mappings', schema=None) as batch_op:
        for _, counter in TABLES:
            batch_op.add_column(sa.Column(counter, sa.Integer(), nullable=False, server_default='0'))
    for table, counter in TABLES:
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.add_column(sa.Column('number', sa.Integer(), nullable=True))
        # the n-th row of its mapping, by id (correlated: the same SQL on SQLite and PostgreSQL)
        op.execute(f"UPDATE {table} SET number = (SELECT COUNT(*) FROM {table} AS earlier "
                   f"WHERE earlier.mapping_id = {table}.mapping_id AND earlier.id <= {table}.id)")
        op.execute(f"UPDATE mappings SET {counter} = (SELECT COUNT(*) FROM {table} "
                   f"WHERE {table}.mapping_id = mappings.id)")
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.alter_column('number', existing_type=sa.Integer(), nullable=False)
            batch_op.create_unique_constraint(f'uq_{table}_mapping_number', ['mapping_id', 'number'])


def downgrade() -> None:
    for table, _ in TABLES:
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.drop_constraint(f'uq_{table}_mapping_number', type_='unique')
            batch_op.drop_column('number')
    with op.batch_alter_table('mappings', schema=None) as batch_op:
        for _, counter in reversed(TABLES):
            batch_op.drop_column(counter)
