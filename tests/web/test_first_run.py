"""First run in the browser (issue 38): with no account, / leads to a one-time setup page guarded by the code the
server prints at start; the code makes one admin, then the page is gone. Real SQLite file, real server, real
Chromium."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from tests.web.conftest import LiveServer
from tests.web.test_browser import browser  # noqa: F401  (fixture)

CODE = re.compile(r"first run: .*one-time code (\S+) ")


def fresh_settings(tmp_path, tiny_model) -> Settings:
    """A new installation: its own data dir and SQLite file, no account."""
    return Settings.from_env(env={}, data_dir=tmp_path / "fresh", model=tiny_model, threads=1)


def printed_code(capsys) -> str:
    found = CODE.search(capsys.readouterr().out)
    assert found, "the server printed no first-run code"
    return found.group(1)


def test_setup_needs_the_printed_code_and_then_is_gone(tmp_path, tiny_model, capsys):
    with TestClient(create_app(fresh_settings(tmp_path, tiny_model))) as c:
        code = printed_code(capsys)
        r = c.get("/", headers={"accept": "text/html"}, follow_redirects=True)
        assert r.url.path == "/setup" and "one-time code" in r.text
        r = c.post("/setup", data={"code": "wrong", "username": "chief", "password": "long-password-1"})
        assert r.status_code == 403 and "wrong setup code" in r.text
        r = c.post("/setup", data={"code": code, "username": "chief", "password": "short"})
        assert r.status_code == 422 and "password" in r.text
        r = c.post("/setup", data={"code": code, "username": "chief", "password": "long-password-1"},
                   follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/"
        assert c.get("/api/me").json()["role"] == "admin"  # logged in by the setup
        again = TestClient(c.app)
        assert again.post("/setup", data={"code": code, "username": "x", "password": "long-password-2"}
                          ).status_code == 404
        assert again.get("/setup").status_code == 404
        assert again.get("/login", follow_redirects=False).status_code == 200


def test_no_code_when_an_account_exists(settings, capsys):
    with TestClient(create_app(settings)) as c:
        assert "first run" not in capsys.readouterr().out
        assert c.get("/setup").status_code == 404
        r = c.post("/setup", data={"code": "guess", "username": "x", "password": "long-password-2"})
        assert r.status_code == 404


def test_first_run_in_the_browser(browser, tmp_path, tiny_model, capsys):  # noqa: F811
    with LiveServer(fresh_settings(tmp_path, tiny_model)) as server:
        code = printed_code(capsys)
        context = browser.new_context(viewport={"width": 1280, "height": 720}, base_url=server.url)
        page = context.new_page()
        page.goto("/")
        page.wait_for_url("**/setup")
        page.fill("#setup [name=code]", code)
        page.fill("#setup [name=username]", "chief")
        page.fill("#setup [name=password]", "long-password-1")
        page.click("#setup button[type=submit]")
        page.wait_for_selector("#current-user")
        assert "chief (admin)" in page.inner_text("#current-user")
        page.goto("/setup")
        assert "set up already" in page.content()
        context.close()
