"""Backups include every file the database names: a retrained model version kept in the data dir travels
with the archive, is re-pointed at the restored data dir and is the model the restored server runs; the
restore check reports a file the database names that is missing; archives and the database are owner-only."""

from __future__ import annotations

import io
import stat
import tarfile

from fastapi.testclient import TestClient

from app.cli import main
from app.db import make_engine, make_session_factory
from app.main import create_app
from app.ml.model_card import load_card
from app.services import model_versions
from app.services.predictions import ModelHandle
from tests.conftest import make_tiny_model
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job


def _cli(monkeypatch, capsys, argv):
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_backup_restore_keeps_a_retrained_model_active(settings, tmp_path, monkeypatch, capsys):
    if settings.database_url.startswith("postgresql"):
        return  # backup/restore is for SQLite installations (PostgreSQL: pg_dump), tested in test_accounts_cli
    (settings.data_dir / "models" / "retrain-1").mkdir(parents=True)
    retrained = make_tiny_model(settings.data_dir / "models" / "retrain-1" / "tiny-retrained.onnx", seed=7)
    engine = make_engine(settings.database_url)
    with make_session_factory(engine)() as session:
        row = model_versions.register(session, load_card(retrained), retrained, source="retrain")
        model_versions.activate(session, ModelHandle(None, "none"), row.id, actor="tests", threads=1)
        version_id, sha = row.id, row.sha256
    engine.dispose()
    with TestClient(create_app(settings)) as c:
        assert c.get("/healthz").json()["model"]["sha256"] == sha
        flight = c.post("/api/flights", json={"name": "b"}, headers=bearer("analyst")).json()
        up = c.post(f"/api/flights/{flight['id']}/media", files=[("files", ("a.jpg", encode(synthetic_rgb()),
                                                                            "image/jpeg"))],
                    headers=bearer("analyst")).json()
        wait_job(lambda u: c.get(u, headers=bearer("analyst")), up[0]["prediction"]["job"]["id"])

    monkeypatch.delenv("GROUNDRISK_DATABASE_URL", raising=False)
    archive, other = tmp_path / "backup.tar.gz", tmp_path / "restored"
    code, out, _ = _cli(monkeypatch, capsys, ["backup", "--out", str(archive), "--data-dir", str(settings.data_dir)])
    assert code == 0, out
    assert stat.S_IMODE(archive.stat().st_mode) == 0o600
    assert stat.S_IMODE((settings.data_dir / "groundrisk.sqlite3").stat().st_mode) == 0o600
    with tarfile.open(archive) as tar:
        names = set(tar.getnames())
    assert {"models/retrain-1/tiny-retrained.onnx", "models/retrain-1/tiny-retrained.card.json"} <= names

    code, out, err = _cli(monkeypatch, capsys, ["restore", str(archive), "--data-dir", str(other)])
    assert code == 0 and "every file the database names is present" in out, err
    restored = other / "models" / "retrain-1" / "tiny-retrained.onnx"
    assert restored.is_file()
    settings_b = settings.from_env(env={}, data_dir=other, model=settings.model, threads=1)
    with TestClient(create_app(settings_b)) as c:
        assert c.get("/healthz").json()["model"]["sha256"] == sha  # the retrained model runs, not the configured
        versions = c.get("/api/models", headers=bearer("admin")).json()
        assert next(v for v in versions if v["is_active"])["id"] == version_id

    next((settings.data_dir / "files" / "mask").rglob("*.png")).unlink()  # a file lost before the backup
    archive2, third = tmp_path / "backup2.tar.gz", tmp_path / "third"
    assert _cli(monkeypatch, capsys, ["backup", "--out", str(archive2), "--data-dir", str(settings.data_dir)])[0] == 0
    code, out, err = _cli(monkeypatch, capsys, ["restore", str(archive2), "--data-dir", str(third)])
    assert code == 1 and "1 files the database names are missing: prediction.mask_sha256 = " in err
