"""Issue 35 LOW: usernames are unique whatever their case ('ADMIN' cannot sit beside 'admin'), and a password
must be more than eight characters: common ones, all digits, one or two characters, or the username are refused,
through the API and the service the CLI and first-run page use."""

from __future__ import annotations

import pytest

from app.services import accounts
from tests.web.conftest import bearer


@pytest.mark.parametrize("password", ["password", "12345678", "Password1", "aaaaaaaaaaaa", "abababab", "carol-smith"])
def test_weak_passwords_are_refused(app_client, password):
    r = app_client.post("/api/users", json={"username": "carol-smith", "role": "annotator", "password": password},
                        headers=bearer("admin"))
    assert r.status_code == 422 and "password:" in r.json()["detail"], r.text


def test_a_good_password_passes_and_names_are_unique_whatever_their_case(app_client):
    ok = app_client.post("/api/users", json={"username": "carol", "role": "annotator", "password": "tall-oak-river"},
                         headers=bearer("admin"))
    assert ok.status_code == 201, ok.text
    for name in ("ADMIN", "Carol"):
        r = app_client.post("/api/users", json={"username": name, "role": "annotator", "password": "tall-oak-river"},
                            headers=bearer("admin"))
        assert r.status_code == 409 and "differ only by case" in r.json()["detail"], r.text
    assert accounts.password_problem("tall-oak-river") is None
