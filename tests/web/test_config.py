"""Settings: defaults < env < overrides, the default SQLite URL in the data dir, documented fields, and the only
reader of the environment."""

from __future__ import annotations

import ast
from dataclasses import fields
from pathlib import Path

import pytest

from app.config import SETTINGS_HELP, Settings, SettingsError


def test_precedence_and_default_database(tmp_path):
    env = {"GROUNDRISK_DATA_DIR": str(tmp_path / "env"), "GROUNDRISK_PORT": "9001", "GROUNDRISK_MAX_PIXELS": "1000"}
    s = Settings.from_env(env=env)
    assert s.port == 9001 and s.max_pixels == 1000 and s.data_dir == tmp_path / "env"
    assert s.database_url == f"sqlite:///{(tmp_path / 'env').resolve() / 'groundrisk.sqlite3'}"
    s = Settings.from_env(env=env, port=8123, data_dir=tmp_path / "flag", host=None)
    assert s.port == 8123 and s.data_dir == tmp_path / "flag" and s.host == "127.0.0.1"
    url = Settings.from_env(env={**env, "GROUNDRISK_DATABASE_URL": "sqlite:////x/y.db"}).database_url
    assert url == "sqlite:////x/y.db"
    assert Settings.from_env(env={"GROUNDRISK_MODEL": "m.onnx"}).model == Path("m.onnx")


def test_bad_values_name_the_variable():
    with pytest.raises(SettingsError, match="GROUNDRISK_PORT"):
        Settings.from_env(env={"GROUNDRISK_PORT": "eighty"})
    for name in ("LOGIN_MAX_FAILURES", "LOGIN_WINDOW_S"):
        with pytest.raises(SettingsError, match=f"GROUNDRISK_{name}=.*must be positive"):
            Settings.from_env(env={f"GROUNDRISK_{name}": "0"})
    with pytest.raises(SettingsError, match="unknown settings: colour"):
        Settings.from_env(env={}, colour="red")


def test_every_setting_is_documented():
    assert set(SETTINGS_HELP) == {f.name for f in fields(Settings)}
    assert all(SETTINGS_HELP[name].startswith(f"GROUNDRISK_{name.upper()}:") for name in SETTINGS_HELP)


def test_serve_help_lists_every_setting(capsys):
    from app.cli import main

    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    out = capsys.readouterr().out
    assert all(f"GROUNDRISK_{name.upper()}:" in out for name in SETTINGS_HELP)


def test_only_the_settings_read_the_environment():
    """Every GROUNDRISK_* variable is read in one place, app/config.py (entry points pass Settings' values on)."""
    app = Path(__file__).resolve().parents[2] / "app"
    readers = sorted(str(path.relative_to(app.parent)) for path in app.rglob("*.py")
                     for node in ast.walk(ast.parse(path.read_text()))
                     if isinstance(node, ast.Attribute) and node.attr in ("environ", "getenv")
                     or isinstance(node, ast.alias) and node.name in ("environ", "getenv"))
    assert sorted(set(readers)) == ["app/config.py"]
