"""Alembic environment for the registry: always online, on a connection handed in by code.

`icocal.store.migrate` builds the Alembic Config in code and puts an open SQLAlchemy
Connection into `config.attributes["connection"]`, so an installed package migrates without
any alembic.ini on disk.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import text
from sqlalchemy.engine import Connection

from icocal.store.schema import metadata


def run_migrations(connection: Connection) -> None:
    # One transaction around the whole upgrade, begun by us: on SQLite the connection carries
    # the write option, so this is BEGIN IMMEDIATE and two processes migrate one at a time.
    with connection.begin():
        if connection.dialect.name == "postgresql":
            # Two daemons starting at once must not both create the tables: serialise
            # migrations per schema with a transaction-scoped advisory lock.
            connection.execute(text("SELECT pg_advisory_xact_lock(hashtext(current_schema()))"))
        context.configure(
            connection=connection,
            target_metadata=metadata,
            render_as_batch=connection.dialect.name == "sqlite",  # SQLite cannot ALTER much
        )
        context.run_migrations()


connection = context.config.attributes.get("connection")
if connection is None or context.is_offline_mode():
    raise RuntimeError("icocal registry migrations run online through icocal.store.migrate")
run_migrations(connection)
