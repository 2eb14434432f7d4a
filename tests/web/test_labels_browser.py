"""The correction editor in a real browser: paint strokes, undo one, save, submit, accept (another user);
stroke latency on 1500x1000 and 6000x4000 images (printed)."""

from __future__ import annotations

import statistics

import cv2
import httpx
import numpy as np
import pytest

from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser, log_in, scene, shot  # noqa: F401  (the module-scoped fixture)


def _upload(live_server, rgb: np.ndarray, name: str, fmt: str = "PNG") -> tuple[int, int]:
    with httpx.Client(base_url=live_server.url, timeout=180, headers=bearer("analyst")) as http:
        flight = http.post("/api/flights", json={"name": f"edit {name}"}).json()["id"]
        mime = "image/png" if fmt == "PNG" else "image/jpeg"
        kw = {"quality": 85} if fmt == "JPEG" else {}
        files = [("files", (name, encode(rgb, fmt, **kw), mime))]
        (item,) = http.post(f"/api/flights/{flight}/media", files=files).json()
        assert wait_job(http.get, item["prediction"]["job"]["id"], timeout=240)["status"] == "done"
    return flight, item["id"]


def _context(browser, live_server, role):  # noqa: F811
    context = browser.new_context(viewport={"width": 1400, "height": 900}, base_url=live_server.url)
    page = context.new_page()
    problems: list[str] = []
    page.on("pageerror", lambda exc: problems.append(f"page error: {exc}"))
    page.on("console", lambda m: problems.append(f"console: {m.text}") if m.type == "error" else None)
    log_in(page, role)
    return context, page, problems


def _open_editor(page, media_id):
    page.goto(f"/media/{media_id}")
    page.wait_for_selector("#viewer-app[data-ready=true]", timeout=60_000)
    page.focus("#viewport")
    page.keyboard.press("e")
    page.wait_for_selector("#viewer-app[data-editor-ready=true]", timeout=60_000)


def _drag(page, points, steps=12):
    box = page.locator("#viewport").bounding_box()
    page.mouse.move(box["x"] + points[0][0], box["y"] + points[0][1])
    page.mouse.down()
    for x, y in points[1:]:
        page.mouse.move(box["x"] + x, box["y"] + y, steps=steps)
    page.mouse.up()


LABELS_SHA = """() => { const l = window.groundrisk.editor.labels(); let h = 0;
  for (let i = 0; i < l.length; i++) h = (h * 31 + l[i]) >>> 0; return h; }"""


def _hash(ids: np.ndarray) -> int:
    h = 0
    for v in ids.ravel().tolist():
        h = (h * 31 + v) & 0xFFFFFFFF
    return h


def test_paint_undo_save_submit_accept(browser, live_server):  # noqa: F811
    _, media_id = _upload(live_server, scene(450, 300), "field.png")
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, media_id)
    page.keyboard.press("1")  # class 15 (person): two digits
    page.keyboard.press("5")
    _drag(page, [(300, 300), (600, 320)])
    after_one = int(page.get_attribute("#viewer-app", "data-edited"))
    assert after_one > 0
    page.keyboard.press("]")
    page.keyboard.press("9")  # roof
    _drag(page, [(400, 500), (700, 600)])
    after_two = int(page.get_attribute("#viewer-app", "data-edited"))
    assert after_two > after_one
    page.keyboard.press("Control+z")
    assert int(page.get_attribute("#viewer-app", "data-edited")) == after_one
    page.keyboard.press("Control+Shift+z")
    assert int(page.get_attribute("#viewer-app", "data-edited")) == after_two
    page.keyboard.press("Control+z")
    page.keyboard.press("g")  # flood fill one region with class 9
    box = page.locator("#viewport").bounding_box()
    page.mouse.click(box["x"] + 200, box["y"] + 700)
    fills = page.evaluate("() => window.groundrisk.editor.stats().fillMs.length")
    before = int(page.get_attribute("#viewer-app", "data-edited"))
    page.keyboard.press("w")  # superpixel wand: one click paints a whole superpixel
    page.click("#class-picker [data-class='2']")  # dirt, from the palette (scrolls the page)
    page.evaluate("() => window.scrollTo(0, 0)")
    box = page.locator("#viewport").bounding_box()
    page.mouse.click(box["x"] + 800, box["y"] + 250)
    page.wait_for_function("(n) => window.groundrisk.editor.stats().fillMs.length > n", arg=fills, timeout=60_000)
    after_wand = int(page.get_attribute("#viewer-app", "data-edited"))
    wand = page.evaluate("() => { const e = window.groundrisk.editor, c = e.lastChange();"
                         " return [c.pixels, c.value, e.undoDepth()]; }")
    assert wand[0] > 10 and wand[1] == 2, (wand, before, after_wand)
    page.keyboard.press("p")  # polygon: three vertices, Enter closes (class 13 typed as two digits)
    page.keyboard.press("1")
    page.keyboard.press("3")
    for x, y in ((850, 400), (950, 420), (900, 520)):
        page.mouse.click(box["x"] + x, box["y"] + y)
    vertices = page.evaluate("() => [window.groundrisk.editor.vertices(), window.groundrisk.editor.tool()]")
    page.keyboard.press("Enter")
    poly = page.evaluate("() => { const e = window.groundrisk.editor, c = e.lastChange();"
                         " return [c.pixels, e.undoDepth()]; }")
    assert poly[0] > 100 and poly[1] == wand[2] + 1, (poly, wand, vertices)
    page.keyboard.press("t")  # show the prediction, then the correction again
    assert "prediction" in page.inner_text("#show-toggle")
    page.keyboard.press("t")
    page.keyboard.press("x")  # the eraser returns pixels to the prediction
    _drag(page, [(300, 300), (350, 305)])
    expected = page.evaluate(LABELS_SHA)
    shot(page, "editor.png")
    page.click("#save")
    page.wait_for_selector("#editor-msg .ok:has-text('saved v1')")
    page.click(".label-version .submit")
    page.wait_for_selector(".label-version .badge.submitted")
    context.close()
    assert not problems, problems

    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as http:
        (label,) = http.get(f"/api/media/{media_id}/labels").json()
        png = http.get(f"/api/labels/{label['id']}.png").content
    ids = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert _hash(ids) == expected and label["author"] == "annotator" and label["changed_share"] > 0

    context, page, problems = _context(browser, live_server, "analyst")
    page.goto(f"/media/{media_id}")
    page.wait_for_selector(".label-version .badge.submitted")
    page.fill("#review-comment", "looks right")
    page.click(".label-version .accept")
    page.wait_for_selector(".label-version .badge.accepted")
    shot(page, "editor_accepted.png")
    context.close()
    assert not problems, problems


STROKE_JS = """async ([n, size]) => {
  const ed = window.groundrisk.editor, W = window.groundrisk.viewer.width, H = window.groundrisk.viewer.height;
  ed.setTool('brush'); ed.setSize(size);
  const frames = [];
  ed.beginStroke(W * 0.2, H * 0.3); ed.resetStats();
  let last = performance.now();
  for (let i = 0; i < n; i++) {
    ed.strokeTo(W * (0.2 + 0.6 * i / n), H * (0.3 + 0.2 * Math.sin(i / 7)));
    await new Promise(requestAnimationFrame);
    const now = performance.now(); frames.push(now - last); last = now;
  }
  ed.endStroke();
  const q = (a, p) => { const s = [...a].sort((u, v) => u - v);
    return s[Math.min(s.length - 1, Math.floor(s.length * p))]; };
  const { moveMs, flushMs } = ed.stats();
  return { paint_median: q(moveMs, 0.5), paint_p95: q(moveMs, 0.95),
           flush_median: q(flushMs, 0.5), flush_p95: q(flushMs, 0.95),
           frame_median: q(frames, 0.5), frame_p95: q(frames, 0.95), edited: ed.edited() };
}"""


@pytest.mark.parametrize(("width", "height", "size"), [(1500, 1000, 24), (6000, 4000, 80)])
def test_stroke_latency(browser, live_server, capsys, width, height, size):  # noqa: F811
    rgb = scene(width, height) if width <= 1500 else synthetic_rgb(width, height)
    _, media_id = _upload(live_server, rgb, f"big{width}.jpg", fmt="JPEG")
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, media_id)
    m = page.evaluate(STROKE_JS, [120, size])
    page.evaluate("() => window.groundrisk.editor.resetStats()")
    _drag(page, [(200, 200), (900, 500), (400, 700)], steps=40)  # real mouse events
    real = page.evaluate("() => { const a = [...window.groundrisk.editor.stats().moveMs].sort((u, v) => u - v);"
                         " return [a[Math.floor(a.length / 2)], a[Math.floor(a.length * 0.95)], a.length]; }")
    page.keyboard.press("Control+z")
    page.click("#save")
    page.wait_for_selector("#editor-msg .ok:has-text('saved v1')", timeout=120_000)
    stats_js = "() => { const s = window.groundrisk.editor.stats(); return [s.loadMs, s.saveMs]; }"
    load_ms, save_ms = page.evaluate(stats_js)
    context.close()
    assert not problems, problems
    with capsys.disabled():
        print(f"\n{width}x{height}: editor load (full-res prediction) {load_ms:.0f} ms, save (encode + upload + store)"
              f" {save_ms:.0f} ms")
        print(f"\n{width}x{height} brush {size}px: paint median {m['paint_median']:.2f} ms p95 {m['paint_p95']:.2f} ms;"
              f" canvas update median {m['flush_median']:.2f} ms p95 {m['flush_p95']:.2f} ms;"
              f" frame median {m['frame_median']:.1f} ms p95 {m['frame_p95']:.1f} ms;"
              f" mouse-event paint median {real[0]:.2f} ms p95 {real[1]:.2f} ms over {real[2]} events")
    assert m["edited"] > 0
    limit = 50 if width <= 1500 else 150
    assert statistics.median([m["frame_median"], m["paint_median"] + m["flush_median"]]) < limit


def test_leaving_with_unsaved_edits_asks_and_nothing_is_lost(browser, live_server):  # noqa: F811
    _, first = _upload(live_server, scene(600, 400, seed=3), "first.png")
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        flight = http.get(f"/api/media/{first}").json()["flight_id"]
        files = [("files", ("second.png", encode(scene(600, 400, seed=4), "PNG"), "image/png"))]
        (second,) = http.post(f"/api/flights/{flight}/media", files=files).json()
        assert wait_job(http.get, second["prediction"]["job"]["id"], timeout=240)["status"] == "done"
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, first)
    page.keyboard.press("b")
    _drag(page, [(150, 150), (400, 300), (250, 350)])
    edited = int(page.get_attribute("#viewer-app", "data-edited"))
    assert edited > 500
    prompts: list[str] = []

    def refuse(dialog):
        prompts.append(dialog.type)
        dialog.dismiss()

    page.once("dialog", refuse)
    page.keyboard.press("ArrowRight")  # to the next image: the browser asks, the annotator stays
    page.wait_for_timeout(500)
    assert prompts == ["beforeunload"]
    assert page.url.endswith(f"/media/{first}")
    assert int(page.get_attribute("#viewer-app", "data-edited")) == edited  # nothing lost
    page.keyboard.press("Control+s")
    page.wait_for_selector("#viewer-app[data-saved-label]")
    page.wait_for_function("() => document.querySelector('#viewer-app').dataset.edited === '0'")
    page.keyboard.press("ArrowRight")  # saved: leaves without a prompt
    page.wait_for_url(f"**/media/{second['id']}*")
    assert prompts == ["beforeunload"]
    context.close()
    assert not problems, problems
