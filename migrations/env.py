"""Alembic environment: uses the engine passed by ``app.db.upgrade`` or the URL from alembic.ini/env."""

from __future__ import annotations

import os

from alembic import context

from app import models  # noqa: F401  (registers the tables on Base.metadata)
from app.db import Base, make_engine

config = context.config
target_metadata = Base.metadata


def run_migrations_online() -> None:
    engine = config.attributes.get("engine")
    if engine is None:  # the plain `alembic` CLI
        url = os.environ.get("GROUNDRISK_DATABASE_URL") or config.get_main_option("sqlalchemy.url")
        engine = make_engine(url)
    with engine.connect() as connection:
        context.configure(connection=connection, target_metadata=target_metadata, render_as_batch=True)
        with context.begin_transaction():
            context.run_migrations()
        connection.commit()


run_migrations_online()
