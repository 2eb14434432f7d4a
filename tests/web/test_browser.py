"""The UI in a real browser (Playwright + Debian chromium) against a real uvicorn server.

Skipped when playwright or /usr/bin/chromium is missing, unless CI is set (then they must run).
Screenshots go to artifacts/screenshots/; with GROUNDRISK_UPDATE_DOCS=1 the viewer one also refreshes
docs/screenshot-viewer.png (the README screenshot).
"""

from __future__ import annotations

import base64
import os
import statistics
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from tests.web.conftest import PASSWORDS, bearer, encode, synthetic_rgb, wait_job

CHROMIUM = Path("/usr/bin/chromium")
ROOT = Path(__file__).resolve().parents[2]
SHOTS = ROOT / "artifacts" / "screenshots"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if sync_playwright is None or not CHROMIUM.exists():
        if os.environ.get("CI"):
            pytest.fail("browser tests need playwright and /usr/bin/chromium in CI")
        pytest.skip("playwright or /usr/bin/chromium not installed")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, live_server):
    context = browser.new_context(viewport={"width": 1400, "height": 900}, base_url=live_server.url)
    pg = context.new_page()
    problems: list[str] = []
    pg.on("pageerror", lambda exc: problems.append(f"page error: {exc}"))
    pg.on("console", lambda m: problems.append(f"console: {m.text} {m.location['url']}") if m.type == "error" else None)
    log_in(pg, "analyst")
    yield pg
    context.close()
    expected = "status of 422"  # refused uploads the tests make on purpose
    assert not [p for p in problems if expected not in p], problems


def log_in(page, role: str) -> None:
    """Through the real login page: an anonymous visit is sent to /login and comes back after it."""
    page.goto("/")
    page.wait_for_url("**/login?next=/")
    page.fill("#login [name=username]", role)
    page.fill("#login [name=password]", PASSWORDS[role])
    page.click("#login button[type=submit]")
    page.wait_for_selector("#current-user")
    assert role in page.inner_text("#current-user")


def logged_in_page(browser, base_url: str, role: str, viewport: tuple[int, int] = (1280, 720)):
    """A new context at ``viewport`` whose page is logged in as ``role``: (context, page, errors), where errors
    collects the page's uncaught errors (the tests assert it stays empty)."""
    context = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]}, base_url=base_url)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    log_in(page, role)
    return context, page, errors


def shot(page, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / name))


def scene(width: int = 900, height: int = 600, seed: int = 1) -> np.ndarray:
    """A synthetic nadir-like scene (grass, a road, roofs, trees, a few people), fixed by ``seed``."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width, 3), np.uint8)
    img[:] = (86, 140, 60)
    img = np.clip(img + rng.normal(0, 12, img.shape), 0, 255).astype(np.uint8)
    cv2.line(img, (0, int(height * 0.62)), (width, int(height * 0.45)), (120, 120, 124), int(height * 0.09))
    for _ in range(5):
        x, y = int(rng.integers(0, width - 160)), int(rng.integers(0, int(height * 0.35)))
        cv2.rectangle(img, (x, y), (x + int(rng.integers(80, 160)), y + int(rng.integers(60, 110))), (150, 70, 50), -1)
    for _ in range(14):
        c = (int(rng.integers(0, width)), int(rng.integers(int(height * 0.7), height)))
        cv2.circle(img, c, int(rng.integers(18, 40)), (40, 90, 35), -1)
    for _ in range(6):
        cv2.circle(img, (int(rng.integers(0, width)), int(rng.integers(0, height))), 6, (230, 60, 60), -1)
    return cv2.GaussianBlur(img, (3, 3), 0)


DROP_JS = """([name, b64]) => {
  const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
  const dt = new DataTransfer();
  dt.items.add(new File([bytes], name, {type: 'image/jpeg'}));
  document.getElementById('dropzone').dispatchEvent(new DragEvent('drop', {dataTransfer: dt, bubbles: true}));
}"""


RISK_PIXELS_JS = """() => {
  const img = document.getElementById('layer-risk');
  const c = document.createElement('canvas');
  c.width = img.naturalWidth; c.height = img.naturalHeight;
  const ctx = c.getContext('2d');
  ctx.drawImage(img, 0, 0);
  const d = ctx.getImageData(0, 0, c.width, c.height).data;
  let h = 0;
  for (let i = 0; i < d.length; i += 4) h = (h * 31 + d[i] * 7 + d[i + 1] * 3 + d[i + 2]) >>> 0;
  return h;
}"""


def test_upload_view_toggle_and_edit_table(page, tmp_path, live_server):
    image = tmp_path / "field.png"
    image.write_bytes(encode(scene(), "PNG"))
    page.goto("/")
    page.fill("#new-flight [name=name]", "Depot survey <north> & yard")  # markup in a name stays text
    page.click("#new-flight button[type=submit]")
    page.wait_for_url("**/flights/*")
    page.set_input_files("#file-input", str(image))
    page.wait_for_selector(".thumb.done", timeout=60_000)
    dropped = base64.b64encode(encode(scene(seed=2))).decode()
    page.evaluate(DROP_JS, ["dropped.jpg", dropped])
    page.wait_for_selector(".thumb.done:has-text('dropped.jpg')", timeout=60_000)
    page.set_input_files("#file-input", files=[{"name": "notes.jpg", "mimeType": "image/jpeg", "buffer": b"text"}])
    page.wait_for_selector("#upload-messages .error:has-text('notes.jpg: not an image')")
    assert "Depot survey <north> & yard" in page.inner_text("h1") and page.locator(".thumb").count() == 2
    shot(page, "gallery.png")

    page.click(".thumb.done:has-text('field.png') a")
    page.wait_for_selector("#viewer-app[data-ready=true]", timeout=30_000)
    page.wait_for_function("() => document.getElementById('layer-risk').naturalWidth > 0")
    assert page.is_visible("#layer-risk") and not page.is_visible("#layer-class")
    page.fill("#opacity-risk", "30")
    assert page.eval_on_selector("#layer-risk", "e => e.style.opacity") == "0.3"
    page.fill("#opacity-risk", "60")
    page.focus("#viewport")
    page.keyboard.press("1")
    page.wait_for_function("() => document.getElementById('layer-class').naturalWidth > 0")
    assert page.is_visible("#layer-class")
    page.keyboard.press("c")
    assert not page.is_visible("#layer-class")
    page.keyboard.press("2")
    assert not page.is_visible("#layer-risk")
    page.keyboard.press("r")
    assert page.is_visible("#layer-risk")
    box = page.locator("#viewport").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    assert "risk" in page.inner_text("#readout") and "confidence" in page.inner_text("#readout")
    assert "paper-default v1" in page.inner_text("#table-shown")
    shot(page, "viewer.png")
    if os.environ.get("GROUNDRISK_UPDATE_DOCS"):  # refresh the README screenshot on request only
        page.screenshot(path=str(ROOT / "docs" / "screenshot-viewer.png"))
    before = page.evaluate(RISK_PIXELS_JS)
    media_id = page.get_attribute("#viewer-app", "data-media-id")
    page.keyboard.press("s")
    page.wait_for_selector("#swipe-handle", state="visible", timeout=5000)  # the viewer renders on the next frame
    assert "inset" in page.eval_on_selector("#layers", "e => e.style.clipPath")
    shot(page, "viewer_swipe.png")
    page.keyboard.press("ArrowRight")
    page.wait_for_selector("#filename:has-text('dropped.jpg')")
    page.wait_for_selector("#viewer-app[data-ready=true]")
    page.keyboard.press("ArrowLeft")
    page.wait_for_selector("#filename:has-text('field.png')")

    media = httpx.get(f"{live_server.url}/api/media/{media_id}", headers=bearer("analyst")).json()
    shares = media["prediction"]["class_shares"]
    dominant = max(range(24), key=lambda i: shares[i])
    page.goto("/risk-tables")
    page.wait_for_selector("#versions .version")
    select = f"#level-{dominant}"
    current = page.input_value(select)
    page.select_option(select, "5" if current != "5" else "0")
    assert page.locator(f"tr[data-class-id='{dominant}']").get_attribute("class") == "changed"
    page.fill("#table-note", "browser edit")
    page.click("#save")
    page.wait_for_selector("#editor-ok:has-text('saved paper-default v2')")
    assert "→" in page.inner_text("#versions .version.selected .diff")
    shot(page, "risk_tables.png")

    page.goto(f"/media/{media_id}")
    page.wait_for_selector("#viewer-app[data-ready=true]")
    page.wait_for_function("() => document.getElementById('layer-risk').naturalWidth > 0")
    new_id = page.locator("#table-select option", has_text="v2").get_attribute("value")
    page.select_option("#table-select", new_id)
    page.wait_for_function(f"() => document.getElementById('layer-risk').src.includes('table={new_id}')")
    page.wait_for_function("() => document.getElementById('layer-risk').complete")
    assert "paper-default v2" in page.inner_text("#table-shown")
    assert page.evaluate(RISK_PIXELS_JS) != before
    shot(page, "viewer_table_v2.png")


MEASURE_JS = """async ([frames, zoom, pan]) => {
  const v = window.groundrisk.viewer;
  const view = document.getElementById('viewport');
  const times = [];
  let last = performance.now();
  for (let i = 0; i < frames; i++) {
    v.zoomAt(zoom, view.clientWidth / 2, view.clientHeight / 2);
    v.panBy(i % 2 ? pan : -pan, 0);
    await new Promise(requestAnimationFrame);
    const now = performance.now();
    times.push(now - last);
    last = now;
  }
  times.sort((a, b) => a - b);
  return {median: times[Math.floor(times.length / 2)], p95: times[Math.floor(times.length * 0.95)],
          max: times[times.length - 1], scale: v.view().scale};
}"""


def test_zoom_and_pan_on_a_6000x4000_image(page, live_server, capsys):
    with httpx.Client(base_url=live_server.url, timeout=120, headers=bearer("analyst")) as http:
        flight = http.post("/api/flights", json={"name": "big"}).json()["id"]
        data = encode(synthetic_rgb(6000, 4000), quality=85)
        (item,) = http.post(f"/api/flights/{flight}/media", files=[("files", ("big.jpg", data, "image/jpeg"))]).json()
        assert wait_job(http.get, item["prediction"]["job"]["id"], timeout=180)["status"] == "done"
    page.goto(f"/media/{item['id']}")
    page.wait_for_selector("#viewer-app[data-ready=true]", timeout=60_000)
    page.wait_for_function("() => document.getElementById('layer-risk').naturalWidth > 0")
    assert "size=" in page.get_attribute("#layer-image", "src")  # a preview level, not the 24 Mpx original
    fitted = page.evaluate(MEASURE_JS, [60, 1.0, 4])
    zoom = page.evaluate(MEASURE_JS, [60, 1.06, 2])  # from fit (~0.15) to ~5x deeper
    page.evaluate("() => { const v = window.groundrisk.viewer; v.zoomAt(1 / v.view().scale, 400, 300); }")
    page.wait_for_function("() => !document.getElementById('layer-image').src.includes('size=')", timeout=60_000)
    full = page.evaluate(MEASURE_JS, [60, 1.0, 6])
    shot(page, "viewer_6000x4000_full_res.png")
    with capsys.disabled():
        for name, m in (("pan at fit", fitted), ("zoom in", zoom), ("pan at full res", full)):
            print(f"\n6000x4000 {name}: median frame {m['median']:.1f} ms, p95 {m['p95']:.1f} ms, "
                  f"max {m['max']:.1f} ms ({1000 / m['median']:.0f} fps median)")
    assert statistics.median([fitted["median"], zoom["median"], full["median"]]) < 100
