"""The shared layer view (static/js/layer_view.js) in a real browser (Playwright + /usr/bin/chromium against
uvicorn), on the pages that use it: on the video timeline the hover readout (what is under the pointer, gone
when it leaves), wheel zoom, drag pan and the fit key, the layer keys 1/2/3 and c/r/f, keys left alone while a
button, field, select or the video has focus, the opacity sliders; on the image viewer the +/=/-/0 zoom keys,
dragging the swipe handle, keys left alone while the table select or a field has focus; zooming into a
timeline frame loads its sharper level (a 1280x720 clip; with GROUNDRISK_UPDATE_DOCS=1 its timeline also
refreshes docs/screenshot-timeline.png, the README's).

One server, one processed video and one processed image serve the whole module. Skipped when playwright or
/usr/bin/chromium is missing, unless CI is set (then they must run)."""

from __future__ import annotations

import math
import os
import re
from functools import partial

import cv2
import httpx
import numpy as np
import pytest

from app.risk.decision import UNCERTAIN_BASE
from app.risk.taxonomy import CLASS_NAMES, LEVELS
from tests.web.conftest import LiveServer, bearer, encode, make_settings, wait_job
from tests.web.test_browser import ROOT, browser, page, scene, shot  # noqa: F401  (fixtures)
from tests.web.test_frame_corrections import processed_video
from tests.web.test_video_api import H as VIDEO_H
from tests.web.test_video_api import W as VIDEO_W

pytestmark = pytest.mark.video


@pytest.fixture(scope="module")
def live_server(tmp_path_factory, template_db, tiny_model):
    """One server for the module (overrides the per-test one that ``page`` asks for)."""
    with LiveServer(make_settings(tmp_path_factory.mktemp("layer_view") / "data", template_db, tiny_model)) as s:
        yield s


@pytest.fixture(scope="module")
def media(live_server, tmp_path_factory) -> dict:
    """{video, frames, image, levels}: a processed video, its frames, a processed 600x400 image (its own
    flight) and the default risk table's level per class id."""
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        _, video, frames = processed_video(http.get, http.post, tmp_path_factory.mktemp("clip"))
        flight = http.post("/api/flights", json={"name": "image"}).json()["id"]
        files = [("files", ("scene.jpg", encode(scene(600, 400)), "image/jpeg"))]
        (item,) = http.post(f"/api/flights/{flight}/media", files=files).json()
        assert wait_job(http.get, item["prediction"]["job"]["id"])["status"] == "done"
        (table,) = [t for t in http.get("/api/risk-tables").json() if t["is_default"]]
    return {"video": video, "frames": frames, "image": item["id"], "levels": [e["level"] for e in table["entries"]]}


# ---- helpers ------------------------------------------------------------------------------------------------
TRANSFORM = re.compile(r"translate\(([-\d.e]+)px, ([-\d.e]+)px\) scale\(([-\d.e]+)\)")
STAGE = "document.getElementById('stage').style.transform"
READOUT = re.compile(r"^\((\d+), (\d+)\) (.+) · risk (\d) (.+) · confidence (\d+)%$")
TIMELINE_READOUT = re.compile(r"^\((\d+), (\d+)\) (.+) · (uncertain, treat as )?risk (\d) (.+) · confidence (\d+)%$")


def transform(pg) -> tuple[float, float, float]:
    """(tx, ty, scale) of #stage: view px = image px * scale + t (as CSS serializes it: 6 significant digits)."""
    tx, ty, s = TRANSFORM.fullmatch(pg.evaluate(f"() => {STAGE}")).groups()
    return float(tx), float(ty), float(s)


def changed_transform(pg, action) -> tuple[float, float, float]:
    """Run ``action()``, wait for #stage's transform to change, return the new one."""
    before = pg.evaluate(f"() => {STAGE}")
    action()
    pg.wait_for_function(f"(t) => {STAGE} !== t", arg=before)
    return transform(pg)


def next_frame(pg) -> None:
    """Return after the next animation frame (any render a key scheduled has run by then)."""
    pg.evaluate("() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")


def view_point(pg, fx: float, fy: float) -> tuple[float, float]:
    """Page coordinates of the point at fractions (fx, fy) of #viewport, whole pixels (as mouse events see it)."""
    box = pg.locator("#viewport").bounding_box()
    return round(box["x"] + fx * box["width"]), round(box["y"] + fy * box["height"])


def to_image(pg, x: float, y: float) -> tuple[float, float]:
    """Image pixel under pg point (x, y), from #stage's transform."""
    box = pg.locator("#viewport").bounding_box()
    tx, ty, s = transform(pg)
    return (x - box["x"] - tx) / s, (y - box["y"] - ty) / s


def png(http_get, path: str) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(http_get(path).content, np.uint8), cv2.IMREAD_UNCHANGED)


def open_timeline(pg, media) -> None:
    pg.goto(f"/media/{media['video']}")
    pg.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
    pg.wait_for_function("() => document.getElementById('layer-risk').naturalWidth > 0")
    pg.wait_for_function(f"() => {STAGE} !== ''")


def open_viewer(pg, media) -> None:
    pg.goto(f"/media/{media['image']}")
    pg.wait_for_selector("#viewer-app[data-ready=true]", timeout=30_000)
    pg.wait_for_function("() => document.getElementById('layer-risk').naturalWidth > 0")
    pg.wait_for_function(f"() => {STAGE} !== ''")


def shown(pg, layer: str) -> bool:
    """Whether ``layer``'s image is shown, after checking that its checkbox says the same."""
    visible = pg.evaluate(f"() => !document.getElementById('layer-{layer}').hidden")
    assert pg.is_checked(f"#toggle-{layer}") == visible
    return visible


# ---- video timeline -----------------------------------------------------------------------------------------
def test_timeline_hover_readout(page, media, live_server):  # noqa: F811  (page is logged in as an analyst)
    open_timeline(page, media)
    frame = media["frames"][int(page.get_attribute("#timeline-app", "data-position"))]
    x, y = view_point(page, 0.5, 0.4)
    # the grids load after the frame shows: move (synthetically) until the readout answers, then for real
    page.wait_for_function("""([x, y]) => {
      document.getElementById('viewport').dispatchEvent(new PointerEvent('pointermove',
        { clientX: x, clientY: y, bubbles: true }));
      return document.getElementById('readout').textContent !== '';
    }""", arg=[x, y])
    page.mouse.move(x - 3, y + 2)
    text = page.inner_text("#readout")
    m = TIMELINE_READOUT.match(text)
    assert m, text
    ix, iy = to_image(page, x - 3, y + 2)
    assert (int(m[1]), int(m[2])) == (math.floor(ix), math.floor(iy))
    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as http:
        data = {kind: png(http.get, f"/api/media/{frame['media_id']}/data/{kind}.png?size=1024&source=prediction")
                for kind in ("classes", "confidence", "risk")}  # the risk levels under the page's rule and buffers
    gh, gw = data["classes"].shape[:2]
    at = {k: int(v[min(gh - 1, int(iy * gh / VIDEO_H)), min(gw - 1, int(ix * gw / VIDEO_W))]) for k, v in data.items()}
    uncertain = at["risk"] > UNCERTAIN_BASE
    level = at["risk"] - UNCERTAIN_BASE if uncertain else at["risk"]
    assert (m[3], bool(m[4]), int(m[5]), m[6], int(m[7])) == (CLASS_NAMES[at["classes"]], uncertain, level,
                                                              LEVELS[level].name, round(100 * at["confidence"] / 255))
    assert page.is_visible("#readout")

    page.mouse.move(x + 10, y + 10)  # follows the pointer
    assert page.inner_text("#readout") != text and TIMELINE_READOUT.match(page.inner_text("#readout"))
    page.mouse.move(2, 2)  # off the view: the readout clears and hides
    page.wait_for_function("() => document.getElementById('readout').textContent === ''")
    assert not page.is_visible("#readout")


def test_timeline_rule_and_buffers_selectors_redraw_layer_shares_and_readout(page, media, live_server):  # noqa: F811
    open_timeline(page, media)
    page.select_option("#rule-select", "argmax")
    page.wait_for_function("() => document.getElementById('layer-risk').src.includes('rule=argmax')")
    readout = lambda r: "/data/risk.png" in r.url and "rule=argmax" in r.url and "buffers=none" in r.url  # noqa: E731
    with page.expect_request(readout):  # the readout's risk grid: the same map
        page.select_option("#buffers-select", "none")
    page.wait_for_function("() => document.getElementById('layer-risk').src.includes('buffers=none')")
    assert "rule=argmax" in page.url and "buffers=none" in page.url  # the page's query keeps the choice
    page.wait_for_selector("#plot-caption:has-text('argmax')")
    frame = media["frames"][int(page.get_attribute("#timeline-app", "data-position"))]
    with httpx.Client(base_url=live_server.url, headers=bearer("analyst")) as http:
        tl = http.get(f"/api/media/{media['video']}/timeline.json?rule=argmax&buffers=none").json()
    shown = [f for f in tl["frames"] if f["media_id"] == frame["media_id"]][0]
    assert shown["shares_rule"].startswith("argmax")
    rows = page.inner_text("#shares")
    assert f"raw under {shown['shares_rule']}" in rows  # the side panel shows the argmax shares of that map


def test_timeline_wheel_zoom_drag_pan_and_fit_key(page, media):  # noqa: F811
    open_timeline(page, media)
    fitted = transform(page)
    x, y = view_point(page, 0.3, 0.6)
    under = to_image(page, x, y)
    page.mouse.move(x, y)
    tx, ty, s = changed_transform(page, lambda: page.mouse.wheel(0, -200))  # zoom in about the pointer
    assert s == pytest.approx(fitted[2] * math.exp(200 * 0.0015), rel=1e-5)
    assert to_image(page, x, y) == pytest.approx(under, abs=1e-3)  # the point under the pointer stays
    zoomed = changed_transform(page, lambda: page.mouse.wheel(0, 100))  # and out a little
    assert zoomed[2] == pytest.approx(s * math.exp(-100 * 0.0015), rel=1e-5)
    assert to_image(page, x, y) == pytest.approx(under, abs=1e-3)

    page.mouse.down()  # drag pan: moves by the pointer's offset, same scale
    panned = changed_transform(page, lambda: page.mouse.move(x + 40, y - 25, steps=4))
    page.mouse.up()
    assert panned == pytest.approx((zoomed[0] + 40, zoomed[1] - 25, zoomed[2]), abs=1e-3)
    assert to_image(page, x + 40, y - 25) == pytest.approx(under, abs=1e-3)
    assert page.get_attribute("#timeline-app", "data-position") == "0"  # a drag is no plot click

    page.focus("#viewport")
    assert changed_transform(page, lambda: page.keyboard.press("0")) == pytest.approx(fitted, abs=1e-6)  # fit


def test_timeline_layer_keys_and_opacity_sliders(page, media):  # noqa: F811
    open_timeline(page, media)
    frame = media["frames"][0]
    assert [shown(page, layer) for layer in ("class", "risk", "confidence")] == [False, True, False]
    page.focus("#viewport")
    for on, off, layer in (("1", "c", "class"), ("3", "f", "confidence"), ("c", "1", "class"),
                           ("f", "3", "confidence")):
        page.keyboard.press(on)
        assert shown(page, layer)
        page.wait_for_function(f"() => document.getElementById('layer-{layer}').src.includes("
                               f"'/media/{frame['media_id']}/layers/{layer}.png')")
        page.keyboard.press(off)
        assert not shown(page, layer)
    page.keyboard.press("2")
    assert not shown(page, "risk")
    page.keyboard.press("r")
    assert shown(page, "risk")
    page.keyboard.press("Shift+C")  # upper case too
    assert shown(page, "class")
    page.click("#toggle-class")  # the checkbox does what the key does
    assert not shown(page, "class")

    assert [page.eval_on_selector(f"#layer-{layer}", "e => e.style.opacity")
            for layer in ("class", "risk", "confidence")] == ["0.5", "0.6", "0.5"]
    for layer, value, opacity in (("class", "25", "0.25"), ("risk", "100", "1"), ("confidence", "0", "0")):
        page.fill(f"#opacity-{layer}", value)
        assert page.eval_on_selector(f"#layer-{layer}", "e => e.style.opacity") == opacity, layer


def test_timeline_keys_ignored_while_a_control_has_focus(page, media):  # noqa: F811
    open_timeline(page, media)
    position = "#timeline-app"
    # (arrows on a select or radio button would pick another table or mode: the browser's own doing; a focused
    # button keeps only Space/Enter, so the keys work after clicking step or play: tests/web/test_keys_browser.py)
    for target, *keys in (("#opt-window", "3"), ("#table-select", "f", "2"), ("#mode-raw", "1", "3"),
                         ("#annotated", "c", "ArrowRight"), ("#toggle-risk", "3", "ArrowRight", "r")):
        page.focus(target)
        for key in keys:
            page.keyboard.press(key)
        assert [shown(page, layer) for layer in ("class", "risk", "confidence")] == [False, True, False], target
        assert page.get_attribute(position, "data-position") == "0", target
    assert page.input_value("#opt-window") == "33"  # the field got what was typed (its run's 3, then "3")
    page.focus("#viewport")
    for key in ("Alt+1", "Control+c", "Meta+3"):  # modified keys are the browser's
        page.keyboard.press(key)
    assert [shown(page, layer) for layer in ("class", "risk", "confidence")] == [False, True, False]
    page.keyboard.press("1")  # outside the controls the keys work
    assert shown(page, "class")
    page.keyboard.press("ArrowRight")
    assert page.get_attribute(position, "data-position") == "1"


# ---- image viewer -------------------------------------------------------------------------------------------
def zoom_text(pg) -> float:
    return float(re.fullmatch(r"zoom (\d+)%", pg.inner_text("#zoom-level"))[1])


def test_viewer_zoom_keys(page, media):  # noqa: F811
    open_viewer(page, media)
    fitted = transform(page)
    assert zoom_text(page) == pytest.approx(100 * fitted[2], abs=0.5)
    box = page.locator("#viewport").bounding_box()
    centre = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    under = to_image(page, *centre)
    page.focus("#viewport")
    t = fitted
    for key, factor in (("+", 1.25), ("=", 1.25), ("-", 0.8)):
        scale = t[2] * factor
        t = changed_transform(page, partial(page.keyboard.press, key))
        assert t[2] == pytest.approx(scale, rel=1e-5), key
        assert to_image(page, *centre) == pytest.approx(under, abs=1e-3), key  # about the view's centre
        assert zoom_text(page) == pytest.approx(100 * t[2], abs=0.501), key  # drawn with the transform
    assert t[2] == pytest.approx(fitted[2] * 1.25, rel=1e-5)
    assert changed_transform(page, lambda: page.keyboard.press("0")) == pytest.approx(fitted, abs=1e-6)
    assert zoom_text(page) == pytest.approx(100 * fitted[2], abs=0.5)


def swipe_state(pg) -> tuple[float, float]:
    """(handle's left px in the view, the layers' clip inset from the left in image px)."""
    left, clip = pg.evaluate("""() => [document.getElementById('swipe-handle').style.left,
                                         document.getElementById('layers').style.clipPath]""")
    sides = [float(v.removesuffix("px")) for v in re.fullmatch(r"inset\((.*)\)", clip)[1].split()]
    assert sides[:1] == [0] and len(sides) in (1, 4)  # as CSS writes inset(0 0 0 L): "inset(0px)" for L = 0
    return float(left.removesuffix("px")), sides[-1]


def test_viewer_swipe_handle_drag(page, media):  # noqa: F811
    open_viewer(page, media)
    fitted = transform(page)
    page.focus("#viewport")
    page.keyboard.press("s")
    page.wait_for_selector("#swipe-handle", state="visible")
    assert page.is_checked("#toggle-swipe")
    width = page.evaluate("() => document.getElementById('viewport').clientWidth")
    box = page.locator("#viewport").bounding_box()
    left, clip = swipe_state(page)
    assert left == pytest.approx(width / 2)
    assert clip == pytest.approx((width / 2 - fitted[0]) / fitted[2])

    # to page x: 30% and 80% across the view, over the side panel and the page's left margin (the split stops at
    # the view's edges), whole pixels as mouse events see them
    for target in (round(box["x"] + 0.3 * width), round(box["x"] + 0.8 * width), round(box["x"] + width + 100), 2):
        handle = page.locator("#swipe-handle").bounding_box()  # grabbed in its part inside the view
        grab = (max(handle["x"], box["x"]) + min(handle["x"] + handle["width"], box["x"] + box["width"])) / 2
        page.mouse.move(grab, handle["y"] + handle["height"] / 2)
        page.mouse.down()
        page.mouse.move(target, handle["y"] + handle["height"] / 3, steps=3)
        page.mouse.up()
        x = min(width, max(0, target - box["x"]))
        page.wait_for_function("(x) => Math.abs(parseFloat(document.getElementById('swipe-handle').style.left) - x)"
                               " < 1e-3", arg=x)
        left, clip = swipe_state(page)
        assert clip == pytest.approx(min(600, max(0, (x - fitted[0]) / fitted[2])), abs=1e-3)
        assert transform(page) == fitted  # dragging the handle does not pan

    page.keyboard.press("s")
    page.wait_for_selector("#swipe-handle", state="hidden")
    assert page.evaluate("() => document.getElementById('layers').style.clipPath") == ""


def test_viewer_keys_ignored_while_a_select_or_field_has_focus(page, media):  # noqa: F811
    open_viewer(page, media)
    fitted = transform(page)
    for target in ("#table-select", "#opacity-risk", "#toggle-confidence"):
        page.focus(target)
        for key in ("1", "c", "s", "+", "-", "=", "2"):
            page.keyboard.press(key)
        next_frame(page)
        assert [shown(page, layer) for layer in ("class", "risk", "confidence")] == [False, True, False], target
        assert not page.is_checked("#toggle-swipe") and not page.is_visible("#swipe-handle"), target
        assert transform(page) == fitted, target
    page.focus("#viewport")  # outside them the keys work
    page.keyboard.press("1")
    assert shown(page, "class")
    assert changed_transform(page, lambda: page.keyboard.press("+"))[2] == pytest.approx(fitted[2] * 1.25, rel=1e-5)


@pytest.fixture(scope="module")
def wide_video(live_server, tmp_path_factory) -> int:
    """Media id of a processed 1280x720 clip (16 frames at 4 frames/s, panning over a scene), whose frames have
    256 and 1024 previews."""
    path = tmp_path_factory.mktemp("wide") / "wide.mp4"
    world = scene(1600, 1700, seed=3)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 4, (1280, 720))
    for k in range(16):
        vw.write(cv2.cvtColor(np.ascontiguousarray(world[60 * k:60 * k + 720, 20 * k:20 * k + 1280]),
                              cv2.COLOR_RGB2BGR))
    vw.release()
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        flight = http.post("/api/flights", json={"name": "wide"}).json()["id"]
        (item,) = http.post(f"/api/flights/{flight}/media", files=[("files", ("wide.mp4", path.read_bytes(),
                                                                             "video/mp4"))],
                            data={"video": '{"rate_fps": 4}'}).json()
        assert wait_job(http.get, item["prediction"]["job"]["id"], timeout=120)["status"] == "done"
        assert http.get(f"/api/media/{item['id']}/frames").json()[0]["preview_sizes"] == [256, 1024]
    return item["id"]


def test_timeline_zooming_in_loads_the_sharper_frame(page, wide_video):  # noqa: F811
    page.goto(f"/media/{wide_video}")
    page.wait_for_selector("#timeline-app[data-ready=true]", timeout=30_000)
    page.wait_for_function("() => document.getElementById('layer-image').naturalWidth > 0")
    page.focus("#viewport")
    for _ in range(7):  # to the middle of the clip, where the road is in view
        page.keyboard.press("ArrowRight")
    page.wait_for_selector("#timeline-app[data-position='7']")
    src = "(id) => document.getElementById(id).getAttribute('src')"
    frame = page.get_attribute("#timeline-app", "data-frame-media-id")  # the frame is a media
    page.wait_for_function(f"() => ({src})('layer-image').startsWith('/api/media/{frame}/')"
                           " && document.getElementById('layer-image').complete")
    fitted = page.evaluate(src, "layer-image")
    assert fitted.endswith("?size=1024")  # fitted into the view, the 1024 preview is sharp enough
    assert "size=1024" in page.evaluate(src, "layer-risk")
    shot(page, "timeline.png")
    if os.environ.get("GROUNDRISK_UPDATE_DOCS"):  # the README's timeline screenshot, refreshed on request only
        page.screenshot(path=str(ROOT / "docs" / "screenshot-timeline.png"))
    x, y = view_point(page, 0.5, 0.5)
    page.mouse.move(x, y)
    page.mouse.wheel(0, -600)  # x2.5: the view now needs more than 1024 pixels across
    page.wait_for_function(f"() => ({src})('layer-image').endsWith('/image') && !({src})('layer-risk')"
                           ".includes('size=') && document.getElementById('layer-image').naturalWidth === 1280",
                           timeout=10_000)
    page.mouse.wheel(0, 600)  # zooming out again never trades down to a coarser frame
    next_frame(page)
    page.wait_for_timeout(300)  # longer than the 120 ms debounce: a reload would have started by now
    assert page.evaluate(src, "layer-image").endswith("/image")
