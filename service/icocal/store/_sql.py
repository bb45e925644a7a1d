"""Small SQL helpers shared by the registry modules (dialect-neutral where it matters)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql, sqlite


def insert_or_ignore(
    connection: sa.Connection,
    table: sa.Table,
    values: dict[str, Any],
    conflict_columns: Sequence[str],
    returning: sa.Column[Any] | None = None,
) -> Any:
    """INSERT ... ON CONFLICT DO NOTHING; returns the new key, or None if the row existed.

    Both backends understand ON CONFLICT, which makes concurrent "create if missing" safe
    without catching IntegrityError (on PostgreSQL the loser waits for the winner's commit).
    """
    dialect = postgresql if connection.dialect.name == "postgresql" else sqlite
    statement = (
        dialect.insert(table)
        .values(**values)
        .on_conflict_do_nothing(index_elements=conflict_columns)
    )
    if returning is None:
        connection.execute(statement)
        return None
    return connection.execute(statement.returning(returning)).scalar_one_or_none()
