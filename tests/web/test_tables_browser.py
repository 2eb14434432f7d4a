"""Risk tables in the browser: a role that may not save or choose the default gets no such buttons but a sentence
saying who does, and saving a table without a change is refused with a message naming the version it equals."""

from __future__ import annotations

from app.risk.tables import default_table
from tests.web.test_browser import browser, logged_in_page  # noqa: F401  (fixture)


def _page(browser, live_server, role: str, ready: str = "#save"):  # noqa: F811
    context, page, errors = logged_in_page(browser, live_server.url, role, (1400, 900))
    page.goto("/risk-tables")
    page.wait_for_selector(ready)
    return context, page, errors


def test_a_reader_gets_no_save_or_default_buttons(browser, live_server, http):  # noqa: F811
    entries = [{"class_id": e["class_id"], "level": 0 if e["name"] == "grass" else e["level"]}
               for e in default_table().to_dict()["entries"]]
    r = http.post("/api/risk-tables", json={"name": "grass-free", "note": "t", "entries": entries})
    assert r.status_code == 201
    context, page, errors = _page(browser, live_server, "annotator", "#save-note")  # reads tables, saves none
    page.wait_for_selector("#versions li:has-text('grass-free')")
    assert page.locator("button.make-default").count() == 0 and page.locator("#save").count() == 0
    assert "analysts save versions" in page.inner_text("#save-note")
    context.close()
    assert not errors, errors


def test_saving_without_a_change_is_refused(browser, live_server):  # noqa: F811
    context, page, errors = _page(browser, live_server, "analyst")
    page.click("#save")
    page.wait_for_selector("#editor-error:has-text('no change')")
    assert "version 1" in page.inner_text("#editor-error")
    context.close()
    assert not errors, errors
