"""CLI accounts and backups: user create (password on stdin), token create, backup -> restore round trip."""

from __future__ import annotations

import io
import sqlite3
import tarfile

import pytest
from fastapi.testclient import TestClient

from app.cli import main
from app.config import Settings
from app.main import create_app


def _cli(monkeypatch, capsys, argv, stdin=""):
    monkeypatch.setattr("sys.stdin", io.StringIO(stdin))
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_user_token_backup_restore(tmp_path, monkeypatch, capsys):
    data, other = tmp_path / "data", tmp_path / "restored"
    monkeypatch.delenv("GROUNDRISK_DATA_DIR", raising=False)
    code, out, _ = _cli(monkeypatch, capsys, ["user", "create", "root", "--role", "admin", "--data-dir", str(data)],
                        "a-long-password\n")
    assert code == 0 and "created user root (admin)" in out
    code, _, err = _cli(monkeypatch, capsys, ["user", "create", "root", "--role", "admin", "--data-dir", str(data)],
                        "a-long-password\n")
    assert code == 2 and "already exists" in err
    code, _, err = _cli(monkeypatch, capsys, ["user", "create", "x", "--role", "analyst", "--data-dir", str(data)],
                        "short\n")
    assert code == 2 and "at least 8" in err
    code, token, _ = _cli(monkeypatch, capsys, ["token", "create", "root", "--data-dir", str(data)])
    token = token.strip()
    assert code == 0 and token.startswith("grk_")

    settings = Settings.from_env(env={}, data_dir=data, model=tmp_path / "none.onnx")
    with TestClient(create_app(settings)) as c:
        auth = {"Authorization": f"Bearer {token}"}
        assert c.get("/api/me", headers=auth).json()["username"] == "root"
        fid = c.post("/api/flights", json={"name": "kept"}, headers=auth).json()["id"]
        (data / "files" / "image" / "ab").mkdir(parents=True)
        (data / "files" / "image" / "ab" / "abc.jpg").write_bytes(b"file body")

        archive = tmp_path / "backup.tar.gz"
        code, out, _ = _cli(monkeypatch, capsys, ["backup", "--out", str(archive), "--data-dir", str(data)])
        assert code == 0 and "1 files" in out
    with tarfile.open(archive) as tar:
        assert {"manifest.json", "groundrisk.sqlite3", "files/image/ab/abc.jpg"} <= set(tar.getnames())

    code, _, _ = _cli(monkeypatch, capsys, ["restore", str(archive), "--data-dir", str(other)])
    assert code == 0
    assert (other / "files" / "image" / "ab" / "abc.jpg").read_bytes() == b"file body"
    with sqlite3.connect(other / "groundrisk.sqlite3") as conn:
        assert conn.execute("SELECT name FROM flight WHERE id = ?", (fid,)).fetchone() == ("kept",)
        assert conn.execute("SELECT count(*) FROM audit_events WHERE action = 'flight.create'").fetchone() == (1,)
    code, _, err = _cli(monkeypatch, capsys, ["restore", str(archive), "--data-dir", str(other)])
    assert code == 2 and "--force" in err
    code, _, _ = _cli(monkeypatch, capsys, ["restore", str(archive), "--data-dir", str(other), "--force"])
    assert code == 0


@pytest.mark.parametrize("name", ["../evil", "/abs", "files/../../x"])
def test_restore_refuses_hostile_archives(tmp_path, monkeypatch, capsys, name):
    archive = tmp_path / "bad.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        for member in ("groundrisk.sqlite3", name):
            info = tarfile.TarInfo(member)
            info.size = 1
            tar.addfile(info, io.BytesIO(b"x"))
    code, _, err = _cli(monkeypatch, capsys, ["restore", str(archive), "--data-dir", str(tmp_path / "d")])
    assert code == 2 and "refusing" in err and not (tmp_path / "evil").exists()
