"""Role-aware pages in Chromium: each role sees the controls it can use (the rest are left out with a reason
in words), finds the evidence report from the flight page and the navigation, and an empty gallery says why."""

from __future__ import annotations

import httpx
import pytest

from tests.web.conftest import bearer
from tests.web.test_browser import browser, log_in, logged_in_page  # noqa: F401 (the module-scoped browser fixture)


@pytest.fixture
def flight_id(live_server):
    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as c:
        return c.post("/api/flights", json={"name": "roles"}).json()["id"]


@pytest.mark.parametrize("role, upload, report, export, create", [
    ("analyst", True, True, True, True),
    ("annotator", False, False, True, False),
    ("regulator", False, True, False, False),
])
def test_each_role_sees_the_controls_it_can_use(browser, live_server, flight_id, role, upload, report,  # noqa: F811
                                                export, create):
    context, page, errors = logged_in_page(browser, live_server.url, role)
    assert (page.locator("#new-flight").count() == 1) == create
    assert (page.locator("#new-flight-note").count() == 1) == (not create)
    assert (page.locator("#nav-regulator").count() == 1) == report
    page.goto(f"/flights/{flight_id}")
    page.wait_for_selector("#gallery-empty")
    assert page.inner_text("#gallery-empty") == "No images or videos in this flight yet."
    assert (page.locator("#dropzone").count() == 1) == upload
    assert (page.locator("#upload-note").count() == 1) == (not upload)
    assert (page.locator("#report-links").count() == 1) == report
    assert (page.locator("#export-labels").count() == 1) == export
    if report:
        with page.expect_popup() as popup:
            page.click("#report-links >> text=HTML")
        popup.value.wait_for_url(lambda url: url.startswith("blob:"))  # built with its progress shown, then opened
        popup.value.wait_for_load_state()
        assert "Ground-risk evidence report" in popup.value.content()
    page.select_option("#status-filter", "failed")
    page.wait_for_function("() => document.querySelector('#gallery-empty')?.textContent.includes('failed')")
    assert page.inner_text("#gallery-empty") == "Nothing matches these filters (Status failed)."
    context.close()
    assert not errors, errors


def test_gallery_search_by_file_name(browser, live_server, flight_id):  # noqa: F811
    from tests.web.conftest import encode, synthetic_rgb, variant

    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as c:
        files = [("files", (name, encode(variant(synthetic_rgb(), i)), "image/jpeg"))
                 for i, name in enumerate(("DJI_0001.jpg", "dji_0002.JPG", "roof.jpg"))]
        assert c.post(f"/api/flights/{flight_id}/media", files=files).status_code == 200
        assert [m["filename"] for m in c.get(f"/api/flights/{flight_id}/media", params={"name": "dji"}).json()] \
            == ["DJI_0001.jpg", "dji_0002.JPG"]
    context = browser.new_context(base_url=live_server.url)
    page = context.new_page()
    log_in(page, "analyst")
    page.goto(f"/flights/{flight_id}")
    page.wait_for_function("() => document.querySelectorAll('#gallery figure').length === 3")
    page.fill("#name-filter", "roof")
    page.wait_for_function("() => document.querySelectorAll('#gallery figure').length === 1")
    page.fill("#name-filter", "nothing-like-this")
    page.wait_for_selector("#gallery-empty")
    assert 'name contains "nothing-like-this"' in page.inner_text("#gallery-empty")
    context.close()


def test_an_analyst_deletes_a_file_and_the_flight(browser, live_server, flight_id):  # noqa: F811
    from tests.web.conftest import encode, synthetic_rgb, variant

    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as c:
        files = [("files", (f"{i}.jpg", encode(variant(synthetic_rgb(), i)), "image/jpeg")) for i in range(2)]
        assert c.post(f"/api/flights/{flight_id}/media", files=files).status_code == 200
    context = browser.new_context(base_url=live_server.url)
    page = context.new_page()
    log_in(page, "analyst")
    page.on("dialog", lambda d: d.accept())
    page.goto(f"/flights/{flight_id}")
    page.wait_for_function("() => document.querySelectorAll('#gallery figure').length === 2")
    page.wait_for_function("() => !document.querySelector('#gallery .badge.queued, #gallery .badge.running')")
    page.locator("#gallery figure", has_text="0.jpg").locator("button.delete").click()
    page.wait_for_function("() => document.querySelectorAll('#gallery figure').length === 1")
    page.click("#delete-flight")
    page.wait_for_url(f"{live_server.url}/")
    assert page.locator(f"a[href='/flights/{flight_id}']").count() == 0
    context.close()
    for role in ("annotator", "regulator"):
        ctx = browser.new_context(base_url=live_server.url)
        pg = ctx.new_page()
        log_in(pg, role)
        with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as c:
            other = c.post("/api/flights", json={"name": f"kept for {role}"}).json()["id"]
        pg.goto(f"/flights/{other}")
        pg.wait_for_selector("#gallery-empty")
        assert pg.locator("#delete-flight").count() == 0
        ctx.close()


def test_viewer_controls_per_role(browser, live_server, flight_id):  # noqa: F811
    import numpy as np

    from app.risk.render import encode_png
    from tests.web.conftest import encode, synthetic_rgb, wait_job

    with httpx.Client(base_url=live_server.url, headers=bearer("analyst"), timeout=60) as c:
        (item,) = c.post(f"/api/flights/{flight_id}/media",
                         files=[("files", ("v.png", encode(synthetic_rgb(), "PNG"), "image/png"))]).json()
        wait_job(c.get, item["prediction"]["job"]["id"])
    with httpx.Client(base_url=live_server.url, headers=bearer("annotator"), timeout=60) as c:
        label = c.post(f"/api/media/{item['id']}/labels", data={"parent": f"prediction:{item['prediction']['id']}"},
                       files={"mask": ("m.png", encode_png(np.full((200, 300), 3, np.uint8)), "image/png")}).json()
        c.post(f"/api/labels/{label['id']}/submit")
    seen = {}
    for role in ("regulator", "annotator", "analyst"):
        context, page, errors = logged_in_page(browser, live_server.url, role)
        page.goto(f"/media/{item['id']}")
        page.wait_for_selector("#viewer-app[data-ready=true]")
        page.wait_for_selector(".label-version")
        seen[role] = {"edit": page.locator("#edit-toggle").count(), "accept": page.locator("button.accept").count(),
                      "retrain": page.locator("#retrain").count(), "note": page.locator("#edit-note").count()}
        page.keyboard.press("e")  # no editor for a role that cannot label
        page.wait_for_timeout(200)
        if role == "regulator":
            assert page.get_attribute("#viewer-app", "data-editor-ready") is None
        context.close()
        assert not errors, (role, errors)
    assert seen["regulator"] == {"edit": 0, "accept": 0, "retrain": 0, "note": 1}
    assert seen["annotator"] == {"edit": 1, "accept": 0, "retrain": 0, "note": 0}
    assert seen["analyst"] == {"edit": 1, "accept": 1, "retrain": 0, "note": 0}


@pytest.mark.video
def test_tables_and_timeline_controls_per_role(browser, live_server, tmp_path):  # noqa: F811
    import json

    from tests.web.conftest import wait_job
    from tests.web.test_video_api import make_video

    with httpx.Client(base_url=live_server.url, headers=bearer("analyst"), timeout=60) as c:
        fid = c.post("/api/flights", json={"name": "video roles"}).json()["id"]
        clip = make_video(tmp_path / "r.mp4", frames=16).read_bytes()
        (item,) = c.post(f"/api/flights/{fid}/media", files=[("files", ("r.mp4", clip, "video/mp4"))],
                         data={"video": json.dumps({"rate_fps": 4, "window": 2})}).json()
        wait_job(c.get, item["prediction"]["job"]["id"])
    for role, allowed in (("regulator", False), ("analyst", True)):
        context, page, errors = logged_in_page(browser, live_server.url, role)
        page.goto("/risk-tables")
        page.wait_for_selector("#versions li")
        assert (page.locator("#save").count() == 1) == allowed and (page.locator("#save-note").count() == 1) != allowed
        page.goto(f"/media/{item['id']}")
        page.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
        assert (page.locator("#process-form").count() == 1) == allowed
        assert (page.locator("#correct-frame").count() == 1) == allowed
        if allowed:  # reprocess asks first; declined, nothing is queued
            asked: list[str] = []
            page.once("dialog", lambda d: (asked.append(d.message), d.dismiss()))  # noqa: B023
            page.click("#reprocess")
            page.wait_for_timeout(300)
            assert asked and "replaces this run's" in asked[0]
            with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as c:
                assert len(c.get(f"/api/media/{item['id']}/frames").json()) > 0
        context.close()
        assert not errors, (role, errors)


def test_bulk_actions_on_selected_files(browser, live_server, flight_id):  # noqa: F811
    """Tick files, open the report of the selected only, delete them in one go; a regulator has no bulk writes."""
    from tests.web.conftest import encode, synthetic_rgb, variant

    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as c:
        files = [("files", (f"b{i}.jpg", encode(variant(synthetic_rgb(), i)), "image/jpeg")) for i in range(3)]
        ids = [m["id"] for m in c.post(f"/api/flights/{flight_id}/media", files=files).json()]
    context = browser.new_context(base_url=live_server.url)
    page = context.new_page()
    log_in(page, "analyst")
    page.on("dialog", lambda d: d.accept())
    page.goto(f"/flights/{flight_id}")
    page.wait_for_function("() => document.querySelectorAll('#gallery figure').length === 3")
    page.wait_for_function("() => !document.querySelector('#gallery .badge.queued, #gallery .badge.running')")
    page.click("#bulk-all")
    assert page.inner_text("#bulk-count") == "3 selected" and page.inner_text("#bulk-delete") == "Delete (3)"
    page.locator("#gallery figure", has_text="b2.jpg").locator("input.select").uncheck()
    assert page.inner_text("#bulk-count") == "2 selected"
    href = page.get_attribute("#bulk-report", "href")
    assert href == f"/api/flights/{flight_id}/report.html?media={ids[0]}&media={ids[1]}"
    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as c:
        report = c.get(href.replace("report.html", "report.json")).json()
    assert [m["id"] for m in report["media"]] == ids[:2]
    assert page.inner_text("#bulk-retry") == "Retry failed (0)" and page.is_disabled("#bulk-retry")
    page.click("#bulk-delete")
    page.wait_for_function("() => document.querySelectorAll('#gallery figure').length === 1")
    page.wait_for_selector("#upload-messages .ok:has-text('Delete: 2 of 2 done')")
    assert page.inner_text("#bulk-count") == "0 selected"
    context.close()
    ctx = browser.new_context(base_url=live_server.url)
    pg = ctx.new_page()
    log_in(pg, "regulator")
    pg.goto(f"/flights/{flight_id}")
    pg.wait_for_function("() => document.querySelectorAll('#gallery figure').length === 1")
    assert pg.locator("#bulk-delete").count() == 0 and pg.locator("#bulk-retry").count() == 0
    assert pg.locator("#bulk-report").count() == 1
    ctx.close()
