"""The Models page's retrain Cancel in Chromium (issue 38): a running retrain shows its progress and a Cancel that
asks first (dismissed: it keeps running), then stops it with no model version registered, and Start is offered
again. A real retrain (untrained lite0-segformer, two accepted labels, many epochs) on a real server.

Skipped when playwright, torch or /usr/bin/chromium is missing, unless CI is set (then they must run)."""

from __future__ import annotations

from dataclasses import replace

import httpx
import pytest

from tests.web.conftest import LiveServer, accepted_labels, bearer, make_settings
from tests.web.test_browser import browser, logged_in_page  # noqa: F401  (the module-scoped fixture)

pytestmark = pytest.mark.torch

pytest.importorskip("torch")


def test_cancel_asks_first_then_stops_the_retrain_with_no_version(browser, tmp_path, template_db,  # noqa: F811
                                                                  lite0_model):
    settings = replace(make_settings(tmp_path / "data", template_db, lite0_model),
                       training_data=tmp_path / "no-base-set")
    with LiveServer(settings) as server, httpx.Client(base_url=server.url, timeout=60) as c:
        accepted_labels(c)
        versions = len(c.get("/api/models", headers=bearer("admin")).json())
        context, page, errors = logged_in_page(browser, server.url, "admin")
        page.goto("/models")
        page.wait_for_function("() => document.getElementById('retrain-labels').textContent.includes('2 accepted')")
        page.fill("#retrain-epochs", "500")  # far more than runs before the cancel
        page.once("dialog", lambda d: d.accept())
        page.click("#retrain-start")
        page.wait_for_selector("#retrain-card[data-state=running]", timeout=60_000)
        assert page.is_disabled("#retrain-start") and page.is_visible("#retrain-progress")

        asked: list[str] = []
        page.once("dialog", lambda d: (asked.append(d.message), d.dismiss()))
        page.click("#retrain-cancel")
        page.wait_for_timeout(1500)  # a poll or two: still running
        job = c.get("/api/models/retrain", headers=bearer("admin")).json()
        assert job["state"] == "running" and "No model is registered" in asked[0], (job, asked)
        assert f"Cancel retrain job {job['job']['id']}?" in asked[0]

        page.once("dialog", lambda d: d.accept())
        page.click("#retrain-cancel")
        page.wait_for_selector("#retrain-card[data-state=cancelled]", timeout=120_000)
        assert "cancelled" in page.inner_text("#retrain-state") and page.is_enabled("#retrain-start")
        assert page.is_hidden("#retrain-cancel") and page.is_hidden("#retrain-progress")
        assert c.get(f"/api/jobs/{job['job']['id']}", headers=bearer("admin")).json()["status"] == "cancelled"
        assert len(c.get("/api/models", headers=bearer("admin")).json()) == versions  # nothing registered
        context.close()
        assert not errors, errors
