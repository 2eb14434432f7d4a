"""Database set-up: migrations are idempotent and reversible; connections get WAL and foreign keys."""

from __future__ import annotations

import pytest
from alembic import command
from alembic.config import Config
from sqlalchemy import inspect, text
from sqlalchemy.exc import IntegrityError

from app.db import MIGRATIONS_DIR, make_engine, upgrade

ORPHAN_MEDIA = ("INSERT INTO media (flight_id, kind, filename, mime, width, height, size_bytes, sha256, preview_sizes,"
                " created_at) VALUES (99, 'image', 'a', 'image/png', 1, 1, 1, 'x', '[]', '2026-01-01')")


def test_upgrade_pragmas_and_downgrade(tmp_path):
    url = f"sqlite:///{tmp_path / 'new' / 'db.sqlite3'}"
    upgrade(url)
    upgrade(url)  # already at head: a no-op
    engine = make_engine(url)
    with engine.connect() as conn:
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        with pytest.raises(IntegrityError):
            conn.execute(text(ORPHAN_MEDIA))
    assert {"flight", "media", "prediction", "risk_table", "job"} <= set(inspect(engine).get_table_names())
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.attributes["engine"] = engine
    command.downgrade(cfg, "base")
    assert set(inspect(engine).get_table_names()) == {"alembic_version"}
    engine.dispose()
