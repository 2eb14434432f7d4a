"""Issue 35 (9): a backup carries the installation's keys (signing/: the report-signing key and the audit chain's
key), so a report PDF issued before the restore still verifies on the restored installation (not "signed with
another key") and its audit trail still checks out; the restored database and keys are owner-only at once."""

from __future__ import annotations

import io
import stat
import tarfile

import pytest
from fastapi.testclient import TestClient

from app.cli import main
from app.main import create_app
from app.services.audit import KEY_FILE
from app.services.signing import KEY_FILE as SIGNING_KEY
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job


def _cli(monkeypatch, capsys, argv) -> tuple[int, str]:
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out + out.err


@pytest.mark.pdf
def test_a_restore_still_verifies_an_earlier_pdf(settings, tmp_path, monkeypatch, capsys):
    if settings.database_url.startswith("postgresql"):
        return  # backup/restore is for SQLite installations
    with TestClient(create_app(settings)) as c:
        flight = c.post("/api/flights", json={"name": "kept"}, headers=bearer("analyst")).json()["id"]
        (item,) = c.post(f"/api/flights/{flight}/media", headers=bearer("analyst"),
                         files=[("files", ("a.jpg", encode(synthetic_rgb()), "image/jpeg"))]).json()
        wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
        pdf = c.get(f"/api/flights/{flight}/report.pdf", headers=bearer("regulator")).content
        public_key = c.get("/api/signing-key", headers=bearer("regulator")).json()["public_key"]

    monkeypatch.delenv("GROUNDRISK_DATABASE_URL", raising=False)
    archive, other = tmp_path / "backup.tar.gz", tmp_path / "restored"
    code, out = _cli(monkeypatch, capsys, ["backup", "--out", str(archive), "--data-dir", str(settings.data_dir)])
    assert code == 0, out
    with tarfile.open(archive) as tar:
        assert {f"signing/{SIGNING_KEY}", f"signing/{KEY_FILE}"} <= set(tar.getnames())
    code, out = _cli(monkeypatch, capsys, ["restore", str(archive), "--data-dir", str(other)])
    assert code == 0, out
    for path in (other / "groundrisk.sqlite3", other / "signing" / SIGNING_KEY, other / "signing" / KEY_FILE):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path  # before any server start
    assert stat.S_IMODE((other / "signing").stat().st_mode) == 0o700
    code, out = _cli(monkeypatch, capsys, ["audit", "verify", "--data-dir", str(other)])
    assert code == 0 and "audit trail intact" in out, out

    restored = settings.from_env(env={}, data_dir=other, model=settings.model, threads=1)
    with TestClient(create_app(restored)) as c:
        assert c.get("/api/signing-key", headers=bearer("regulator")).json()["public_key"] == public_key
        verdict = c.post("/api/reports/verify-pdf", content=pdf,
                         headers=bearer("regulator") | {"content-type": "application/pdf"}).json()
    assert verdict["valid"] and verdict["signature_valid"] and verdict["issued"], verdict
