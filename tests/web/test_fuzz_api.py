"""Schemathesis against the OpenAPI schema on a real loopback server, as admin: no request gets a 5xx.

Bounded: at most MAX_EXAMPLES generated requests per operation (a couple of minutes in all on two cores).
Operations that start training are left out (they are covered by their own tests, and cost minutes).
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, settings

from tests.web.conftest import LiveServer, bearer, make_settings

pytestmark = pytest.mark.fuzz

MAX_EXAMPLES = 25
SEEN: dict[str, int] = {}


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory, template_db, tiny_model):
    with LiveServer(make_settings(tmp_path_factory.mktemp("fuzz") / "data", template_db, tiny_model)) as server:
        yield server


def _schema():
    """The app's own OpenAPI document (building it needs no server or database)."""
    from app.config import Settings
    from app.main import create_app

    loaded = schemathesis.openapi.from_dict(create_app(Settings.from_env(env={})).openapi())
    # a raw application/pdf body has no schemathesis serializer: tests/web/test_signed_reports.py sends it bad files
    return loaded.exclude(path_regex=r"^/api/models/(retrain|\{version_id\}/activate)$", method="POST") \
        .exclude(path="/api/reports/verify-pdf", method="POST")


schema = _schema()


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_no_server_errors(case, fuzz_server):
    response = case.call(base_url=fuzz_server.url, headers=bearer("admin"), timeout=30)
    key = f"{case.method} {case.path}"
    SEEN[key] = SEEN.get(key, 0) + 1
    assert response.status_code < 500, (key, response.status_code, response.text[:500])
