"""Alembic migrations run from code, so an installed package can migrate its own database.

The Alembic Config is built here (no alembic.ini): script_location points at the migrations
folder shipped inside the package, and the connection to migrate is handed to env.py through
`Config.attributes`.
"""

from __future__ import annotations

import functools
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy.engine import Engine

from icocal.store.backend import WRITE_OPTION, create_engine, parse_url

MIGRATIONS_DIR = Path(__file__).with_name("migrations")


def alembic_config() -> Config:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.set_main_option("path_separator", "os")
    return config


@functools.cache
def head_revision() -> str:
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert head is not None, "the package ships no migrations"
    return head


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def upgrade_engine(engine: Engine, revision: str = "head") -> None:
    config = alembic_config()
    with engine.execution_options(**{WRITE_OPTION: True}).connect() as connection:
        config.attributes["connection"] = connection
        command.upgrade(config, revision)


def downgrade_engine(engine: Engine, revision: str) -> None:
    config = alembic_config()
    with engine.execution_options(**{WRITE_OPTION: True}).connect() as connection:
        config.attributes["connection"] = connection
        command.downgrade(config, revision)


def migrate(url: str, revision: str = "head") -> None:
    """Upgrade the database at `url` to `revision` (default: newest); Registry.open does this."""
    engine = create_engine(parse_url(url))
    try:
        upgrade_engine(engine, revision)
    finally:
        engine.dispose()


def downgrade(url: str, revision: str) -> None:
    """Step the schema back to `revision` (drops what later revisions added, data included)."""
    engine = create_engine(parse_url(url))
    try:
        downgrade_engine(engine, revision)
    finally:
        engine.dispose()
