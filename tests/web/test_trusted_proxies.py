"""X-Forwarded-For is believed only from GROUNDRISK_TRUSTED_PROXIES (default none): a local client cannot pick
the address the login throttle counts."""

from __future__ import annotations

from dataclasses import replace

import httpx
import pytest
from sqlalchemy import create_engine, text

from tests.web.conftest import LiveServer


def _failed_login_addresses(settings, forwarded: str) -> set[str]:
    with LiveServer(settings) as server, httpx.Client(base_url=server.url) as c:
        r = c.post("/login", data={"username": "nobody", "password": "wrong"}, headers={"X-Forwarded-For": forwarded})
        assert r.status_code == 401
    engine = create_engine(settings.database_url)
    with engine.connect() as db:
        rows = set(db.scalars(text("select address from login_failures")))
    engine.dispose()
    return rows


@pytest.mark.parametrize(("trusted", "seen"), [("", "127.0.0.1"), ("127.0.0.1", "203.0.113.9")])
def test_forwarded_address_only_from_trusted_proxies(settings, trusted, seen):
    assert _failed_login_addresses(replace(settings, trusted_proxies=trusted), "203.0.113.9") == {seen}
