"""The mask editor at a 1280x720 window (issue 18 item 6): its toolbar is on screen without scrolling, picking a
class moves neither the page nor the image, an on-image badge names the current tool and class, landing-zone
markers are off while editing, and the hover readout shows the corrected class ("edited")."""

from __future__ import annotations

import json

from tests.web.test_browser import browser, log_in, scene, shot  # noqa: F401  (the module-scoped fixture)
from tests.web.test_labels_browser import _upload

VIEW = {"width": 1280, "height": 720}


def _within_window(page, selector):
    box = page.locator(selector).bounding_box()
    assert box is not None, selector
    assert box["y"] >= 0 and box["y"] + box["height"] <= VIEW["height"], (selector, box)
    assert box["x"] >= 0 and box["x"] + box["width"] <= VIEW["width"], (selector, box)


def _zones_display(page):
    return page.evaluate("() => getComputedStyle(document.getElementById('zones-layer')).display")


def _badge(page):
    return page.inner_text("#edit-badge")


def test_editor_toolbar_on_screen_badge_zones_and_edited_readout(browser, live_server):  # noqa: F811
    _, media_id = _upload(live_server, scene(450, 300), "layout.png")
    context = browser.new_context(viewport=VIEW, base_url=live_server.url)
    page = context.new_page()
    problems: list[str] = []
    page.on("pageerror", lambda exc: problems.append(f"page error: {exc}"))
    page.on("console", lambda m: problems.append(f"console: {m.text}") if m.type == "error" else None)
    log_in(page, "annotator")
    page.goto(f"/media/{media_id}")
    page.wait_for_selector("#viewer-app[data-ready=true]", timeout=60_000)
    page.wait_for_function("() => ['true', 'error'].includes(document.getElementById('viewer-app').dataset.zonesReady)",
                           timeout=60_000)
    zones = int(page.get_attribute("#viewer-app", "data-zone-count") or 0)
    assert _zones_display(page) != "none"
    assert page.is_hidden("#edit-badge")

    page.focus("#viewport")
    page.keyboard.press("e")
    page.wait_for_selector("#viewer-app[data-editor-ready=true]", timeout=60_000)
    # the whole toolbar is on screen, and the page itself does not scroll
    assert page.evaluate("() => window.scrollY") == 0
    assert page.evaluate("() => document.documentElement.scrollHeight <= window.innerHeight + 1")
    for sel in ("#save", "#undo", "#redo", "#class-picker", "#show-toggle"):
        _within_window(page, sel)
    for tool in ("brush", "eraser", "polygon", "fill", "wand", "segment", "accept", "grabcut"):
        _within_window(page, f"#editor-tools [data-tool={tool}]")
    _within_window(page, "#next-uncertain")
    _within_window(page, "#edit-badge")

    # landing-zone markers are off the image while editing
    assert _zones_display(page) == "none"
    if zones:
        assert not page.locator("#zones-layer g.zone").first.is_visible()

    # the badge names the tool and the class, and follows keys and clicks
    classes = json.loads(page.inner_text("#taxonomy"))["classes"]
    name = {c["id"]: c["name"] for c in classes}
    cls = page.evaluate("() => window.groundrisk.editor.cls()")
    assert "Brush" in _badge(page) and name[cls] in _badge(page)
    page.keyboard.press("x")
    page.wait_for_function("() => document.getElementById('edit-badge').textContent.includes('Eraser')")
    page.click("#editor-tools [data-tool=polygon]")
    page.wait_for_function("() => document.getElementById('edit-badge').textContent.includes('Polygon')")

    # picking a class (the last one: the picker scrolls inside itself) moves neither the page nor the image
    image_before = page.locator("#layer-image").bounding_box()
    scroll_before = page.evaluate("() => window.scrollY")
    last = classes[-1]["id"]
    page.click(f"#class-picker [data-class='{last}']")
    assert page.evaluate("() => window.groundrisk.editor.cls()") == last
    assert page.evaluate("() => window.scrollY") == scroll_before
    assert page.locator("#layer-image").bounding_box() == image_before
    page.wait_for_function("(n) => document.getElementById('edit-badge').textContent.includes(n)", arg=name[last])
    page.keyboard.press(",")  # the previous class, by key
    page.wait_for_function("(n) => document.getElementById('edit-badge').textContent.includes(n)",
                           arg=name[classes[-2]["id"]])

    # paint class 15 (person) with the brush over a pixel the model did not call person; the readout says so
    page.keyboard.press("b")
    page.keyboard.press("1")
    page.keyboard.press("5")
    page.wait_for_function("() => document.getElementById('edit-badge').textContent.includes('person')")
    assert "Brush" in _badge(page)
    box = page.locator("#viewport").bounding_box()
    spot = page.evaluate("""([w, h]) => { const g = window.groundrisk, pred = g.editor.prediction(), vp = g.viewer;
      const W = 450;
      for (let sy = h * 0.3; sy < h * 0.7; sy += 7) for (let sx = w * 0.3; sx < w * 0.7; sx += 7) {
        const [x, y] = vp.toImage(sx, sy);
        if (x < 0 || y < 0 || x >= 450 || y >= 300) continue;
        if (pred[Math.floor(y) * W + Math.floor(x)] !== 15) return [sx, sy]; }
      return null; }""", [box["width"], box["height"]])
    assert spot is not None
    x, y = box["x"] + spot[0], box["y"] + spot[1]
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.up()
    assert int(page.get_attribute("#viewer-app", "data-edited")) > 0
    page.mouse.move(x + 1, y)
    page.mouse.move(x, y)
    readout = page.inner_text("#readout")
    assert "person" in readout and "edited" in readout, readout
    shot(page, "editor_layout_1280x720.png")

    # closing the editor: the markers come back and the badge goes
    page.click("#edit-toggle")
    page.wait_for_function("() => !document.getElementById('viewport').classList.contains('editing')")
    assert _zones_display(page) != "none"
    assert page.is_hidden("#edit-badge")
    page.mouse.move(x + 1, y)
    assert "edited" not in page.inner_text("#readout")
    context.close()
    assert not problems, problems
