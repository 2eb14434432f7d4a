"""The account page in Chromium: an analyst makes a token (shown once, usable at once) and revokes it; an admin
disables a user (whose browser session ends there and then) and enables it again."""

from __future__ import annotations

import httpx

from tests.web.test_browser import browser, log_in, logged_in_page  # noqa: F401 (the module-scoped browser fixture)


def test_tokens_made_and_revoked_in_the_browser(browser, live_server):  # noqa: F811
    context, page, errors = logged_in_page(browser, live_server.url, "analyst")
    page.click("#current-user")
    page.wait_for_url("**/account")
    page.fill("#token-name", "nightly upload")
    page.fill("#token-days", "5")
    page.click("#token-create")
    page.wait_for_selector("#token-secret:not([hidden])")
    token = page.inner_text("#token-secret").split(": ", 1)[1].split()[0]
    assert token.startswith("grk_")
    row = page.locator("#tokens tbody tr", has_text="nightly upload")
    assert "this browser session" in row.inner_text() and row.locator(".state").inner_text() == "active"
    with httpx.Client(base_url=live_server.url) as c:
        assert c.get("/api/me", headers={"Authorization": f"Bearer {token}"}).status_code == 200
        page.on("dialog", lambda d: d.accept())
        row.locator("button.revoke").click()
        page.wait_for_function("() => document.querySelector('#tokens tbody tr .state')"
                               ".textContent.startsWith('revoked')")
        assert c.get("/api/me", headers={"Authorization": f"Bearer {token}"}).status_code == 401
    assert page.locator("#users-app").count() == 0  # not an admin: no user list
    context.close()
    assert not errors, errors


def test_an_admin_disables_and_enables_a_user(browser, live_server):  # noqa: F811
    admin_ctx, annotator_ctx = (browser.new_context(base_url=live_server.url) for _ in range(2))
    admin, annotator = admin_ctx.new_page(), annotator_ctx.new_page()
    log_in(admin, "admin")
    log_in(annotator, "annotator")
    admin.goto("/account")
    row = admin.locator("#users tbody tr[data-user=annotator]")
    row.wait_for()
    admin.on("dialog", lambda d: d.accept())
    row.locator("button.disable").click()
    admin.wait_for_function("() => document.querySelector('#users tr[data-user=annotator] .state')"
                            ".textContent === 'disabled'")
    annotator.goto("/")
    annotator.wait_for_url("**/login?next=/")  # its session ended
    row.locator("button.enable").click()
    admin.wait_for_function("() => document.querySelector('#users tr[data-user=annotator] .state')"
                            ".textContent === 'enabled'")
    log_in(annotator, "annotator")
    admin.check("#token-everyone")
    admin.wait_for_function("() => [...document.querySelectorAll('#tokens tbody tr')]"
                            ".some((r) => r.textContent.includes('annotator'))")
    admin_ctx.close()
    annotator_ctx.close()
