"""Risk tables in the browser: a refused 'Make default' says why (no uncaught promise), and saving a table
without a change is refused with a message naming the version it equals."""

from __future__ import annotations

from app.risk.tables import default_table
from tests.web.test_browser import browser, log_in  # noqa: F401  (fixture)


def _page(browser, live_server, role: str):  # noqa: F811
    context = browser.new_context(viewport={"width": 1400, "height": 900}, base_url=live_server.url)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    log_in(page, role)
    page.goto("/risk-tables")
    page.wait_for_selector("#save")
    return context, page, errors


def test_refused_make_default_says_why(browser, live_server, http):  # noqa: F811
    entries = [{"class_id": e["class_id"], "level": 0 if e["name"] == "grass" else e["level"]}
               for e in default_table().to_dict()["entries"]]
    r = http.post("/api/risk-tables", json={"name": "grass-free", "note": "t", "entries": entries})
    assert r.status_code == 201
    context, page, errors = _page(browser, live_server, "annotator")  # may read tables, not choose the default
    page.locator("button.make-default").first.click()
    page.wait_for_selector("#editor-error:has-text('may not')")
    context.close()
    assert not errors, errors


def test_saving_without_a_change_is_refused(browser, live_server):  # noqa: F811
    context, page, errors = _page(browser, live_server, "analyst")
    page.click("#save")
    page.wait_for_selector("#editor-error:has-text('no change')")
    assert "version 1" in page.inner_text("#editor-error")
    context.close()
    assert not errors, errors
