"""A retrained version in the viewer's model card (Chromium): its held-out verdict is shown, and activating a
version that is not shown better on unseen images asks first (dismissed: nothing changes)."""

from __future__ import annotations

import re
from dataclasses import replace

import httpx
import pytest

from tests.web.conftest import LiveServer, accepted_labels, bearer, make_settings, wait_job
from tests.web.test_browser import SHOTS, browser, logged_in_page  # noqa: F401 (the module-scoped browser fixture)

pytestmark = pytest.mark.torch

pytest.importorskip("torch")


def test_an_untested_retrained_version_is_marked_and_activating_it_asks(browser, tmp_path, template_db,  # noqa: F811
                                                                       lite0_model):
    from playwright.sync_api import expect  # installed where the browser fixture did not skip

    settings = replace(make_settings(tmp_path / "data", template_db, lite0_model),
                       training_data=tmp_path / "no-base-set")
    with LiveServer(settings) as server, httpx.Client(base_url=server.url, timeout=60) as c:
        flight = accepted_labels(c)  # two labels: both train, none is held out
        started = c.post("/api/models/retrain", json={"epochs": 1}, headers=bearer("admin")).json()
        assert wait_job(lambda p: c.get(p, headers=bearer("analyst")), started["job"]["id"],
                        timeout=180)["status"] == "done"
        media = c.get(f"/api/flights/{flight}/media", headers=bearer("analyst")).json()
        media_id = (media["items"] if isinstance(media, dict) else media)[0]["id"]
        new_id = c.get("/api/models/retrain", headers=bearer("analyst")).json()["model_version"]

        context, page, errors = logged_in_page(browser, server.url, "admin")
        page.goto(f"/media/{media_id}")
        version = page.locator(f".model-version[data-model-id='{new_id}']")
        version.wait_for()
        assert version.locator(".verdict").get_attribute("data-verdict") == "unmeasured"
        assert "untested on unseen images" in version.locator(".verdict-reason").inner_text()
        version.locator("summary").click()  # the before / after table
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.locator("#models-card").screenshot(path=str(SHOTS / "retrain_verdict.png"))
        dialogs: list[str] = []

        def answer(dialog, accept: bool) -> None:
            dialogs.append(dialog.message)
            dialog.accept() if accept else dialog.dismiss()

        page.once("dialog", lambda d: answer(d, False))
        version.locator("button.activate").click()
        expect(page.locator("#retrain-msg")).to_have_text("not activated")
        active = [v["id"] for v in c.get("/api/models", headers=bearer("analyst")).json() if v["is_active"]]
        assert new_id not in active and "untested on unseen images" in dialogs[0]
        page.once("dialog", lambda d: answer(d, True))
        version.locator("button.activate").click()
        expect(page.locator("#retrain-msg")).to_have_text(re.compile("^activated"))
        active = [v["id"] for v in c.get("/api/models", headers=bearer("analyst")).json() if v["is_active"]]
        assert active == [new_id] and len(dialogs) == 2
        new_sha = next(v["sha256"] for v in c.get("/api/models", headers=bearer("analyst")).json() if v["id"] == new_id)
        assert new_sha[:12] in page.inner_text("#model-status")  # the header's badge follows (issue 38)
        context.close()
        assert not errors, errors
