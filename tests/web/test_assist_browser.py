"""The editor's model-assisted tools in a real browser (tiny model, real server): taking the predicted segment
under a click (plain, then grown to superpixels), accepting the prediction inside a polygon, a GrabCut box and
the jump to the next region of the review priority (the server's review regions; without stored probabilities,
the confidence map's); each tool is one command that one undo restores exactly."""

from __future__ import annotations

import cv2
import httpx
import numpy as np
import pytest

from app.risk.taxonomy import NUM_CLASSES, PERSON_CLASS_ID
from tests.web.conftest import bearer, grass_prediction
from tests.web.test_assist_api import CX, CY, R, disc_scene
from tests.web.test_browser import browser, scene, shot  # noqa: F401  (the module-scoped fixture)
from tests.web.test_labels_browser import _context, _drag, _open_editor, _upload

LABELS = "() => Array.from(window.groundrisk.editor.labels())"
DONE = "() => window.groundrisk.editor.undoDepth()"
GRASS, GRAVEL = 3, 4  # both level 0 in the shipped table


def _labels(page, width: int, height: int) -> np.ndarray:
    return np.array(page.evaluate(LABELS), np.uint8).reshape(height, width)


def _prediction(live_server, media_id: int) -> np.ndarray:
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        png = http.get(f"/api/media/{media_id}/data/classes.png", params={"source": "prediction"}).content
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)


def _to_image(page, x: float, y: float) -> tuple[float, float]:
    """The image point under view point (x, y) (CSS px from the viewport's corner)."""
    return tuple(page.evaluate("([x, y]) => window.groundrisk.viewer.toImage(x, y)", [x, y]))


def _to_view(page, x: float, y: float) -> tuple[float, float]:
    return tuple(page.evaluate("([x, y]) => window.groundrisk.viewer.toView(x, y)", [x, y]))


def _click(page, x: float, y: float) -> None:
    box = page.locator("#viewport").bounding_box()
    page.mouse.click(box["x"] + x, box["y"] + y)


def test_take_the_predicted_segment_and_undo_it(browser, live_server):  # noqa: F811
    _, media_id = _upload(live_server, scene(450, 300), "segment.png")
    pred = _prediction(live_server, media_id)
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, media_id)
    ix, iy = (int(v) for v in _to_image(page, 420, 380))
    cls = 9 if pred[iy, ix] != 9 else 10
    page.keyboard.press(str(cls)[0])
    if cls >= 10:
        page.keyboard.press(str(cls)[1])
    page.keyboard.press("m")
    page.uncheck("#segment-grow")
    page.evaluate("() => window.scrollTo(0, 0)")  # the checkbox scrolled the page
    assert page.evaluate("() => window.groundrisk.editor.tool()") == "segment"
    before = _labels(page, 450, 300)
    assert (before == pred).all()  # the editor starts from the model's classes
    _click(page, 420, 380)
    page.wait_for_function(f"() => ({DONE})() === 1")
    n, comp = cv2.connectedComponents((pred == pred[iy, ix]).astype(np.uint8), connectivity=4)
    region = comp == comp[iy, ix]
    expected = before.copy()
    expected[region] = cls
    after = _labels(page, 450, 300)
    assert (after == expected).all() and region.sum() > 1, (int(region.sum()), int((after != expected).sum()))
    assert int(page.get_attribute("#viewer-app", "data-edited")) == int(region.sum())
    page.keyboard.press("Control+z")
    assert (_labels(page, 450, 300) == before).all()

    page.check("#segment-grow")  # grown to superpixels: the same segment and whole superpixels around it
    page.evaluate("() => window.scrollTo(0, 0)")
    _click(page, 420, 380)
    page.wait_for_function(f"() => ({DONE})() === 1", timeout=60_000)
    grown = _labels(page, 450, 300) != before
    assert grown[region].all() and grown.sum() >= region.sum()
    assert (_labels(page, 450, 300)[grown] == cls).all()
    page.keyboard.press("Control+z")
    assert (_labels(page, 450, 300) == before).all()
    context.close()
    assert not problems, problems


def test_accept_the_prediction_inside_a_polygon_and_undo_it(browser, live_server):  # noqa: F811
    _, media_id = _upload(live_server, scene(450, 300, seed=2), "accept.png")
    pred = _prediction(live_server, media_id)
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, media_id)
    page.keyboard.press("1")  # class 17 (a class the tiny model never predicts): two digits
    page.keyboard.press("7")
    for _ in range(8):
        page.keyboard.press("]")  # a broad brush
    _drag(page, [(250, 250), (900, 300), (900, 600), (250, 650)])
    painted = _labels(page, 450, 300)
    assert (painted == 17).sum() > 5000
    page.keyboard.press("a")
    view_pts = [(300, 220), (800, 260), (850, 560), (320, 600)]
    for x, y in view_pts:
        _click(page, x, y)
    page.keyboard.press("Enter")
    page.wait_for_function(f"() => ({DONE})() === 2")
    after = _labels(page, 450, 300)
    poly = np.array([_to_image(page, x, y) for x, y in view_pts], np.float32)
    yy, xx = np.mgrid[0:300, 0:450]
    dist = np.array([cv2.pointPolygonTest(poly, (float(x) + 0.5, float(y) + 0.5), True)
                     for x, y in zip(xx.ravel(), yy.ravel())]).reshape(300, 450)
    inside, outside = dist > 1, dist < -1
    assert (after[inside] == pred[inside]).all()  # the model's classes inside
    assert (after[outside] == painted[outside]).all()  # untouched outside
    changed = after != painted
    assert changed.sum() > 2000 and (after[changed] == pred[changed]).all()
    page.keyboard.press("Control+z")
    assert (_labels(page, 450, 300) == painted).all()
    context.close()
    assert not problems, problems


def test_grabcut_box_paints_the_object_and_undo_restores(browser, live_server):  # noqa: F811
    rgb, disc = disc_scene()
    _, media_id = _upload(live_server, rgb, "disc.png")
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, media_id)
    page.keyboard.press("9")  # roof
    page.keyboard.press("k")
    before = _labels(page, 320, 240)
    a, b = _to_view(page, CX - R - 12, CY - R - 12), _to_view(page, CX + R + 12, CY + R + 12)
    _drag(page, [a, b])
    page.wait_for_function(f"() => ({DONE})() === 1", timeout=60_000)
    after = _labels(page, 320, 240)
    got = after == 9
    iou = (got & disc).sum() / (got | disc).sum()
    assert iou > 0.8, iou
    assert (after[~got] == before[~got]).all()
    page.keyboard.press("Control+z")
    assert (_labels(page, 320, 240) == before).all()
    context.close()
    assert not problems, problems


def _media(live_server, media_id: int) -> dict:
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("analyst")) as http:
        return http.get(f"/api/media/{media_id}").json()


OUTLINE = """() => { const o = document.querySelector('.uncertain-outline');
  return ['x', 'y', 'width', 'height'].map((k) => +o.getAttribute(k)); }"""
VIEW = "() => { const v = window.groundrisk.viewer.view(); return [v.scale, v.tx, v.ty]; }"


def _outline_centred(page) -> None:
    """The outlined region is centred in the view."""
    centre = page.evaluate("""() => {
      const o = document.querySelector('.uncertain-outline'), v = window.groundrisk.viewer.view();
      const x = +o.getAttribute('x') + o.getAttribute('width') / 2;
      const y = +o.getAttribute('y') + o.getAttribute('height') / 2;
      const view = document.getElementById('viewport');
      return [x * v.scale + v.tx - view.clientWidth / 2, y * v.scale + v.ty - view.clientHeight / 2]; }""")
    assert max(abs(c) for c in centre) < 1, centre


def test_next_uncertain_region_moves_the_view(browser, live_server, settings):  # noqa: F811
    """'n' walks the server's review regions (the media JSON's review.regions, the viewer's region buttons) in
    their order: doubt about people first, the same doubt about gravel second; Shift+N goes back."""
    w, h = 600, 400
    _, media_id = _upload(live_server, scene(w, h, seed=5), "uncertain.png")
    probs = np.zeros((NUM_CLASSES, h // 4, w // 4), np.float32)  # grass, sure, but for two doubts
    probs[GRASS] = 1.0
    probs[GRASS, 20:40, 30:60], probs[PERSON_CLASS_ID, 20:40, 30:60] = 0.55, 0.45  # the rule says person: x3
    probs[GRASS, 60:80, 90:130], probs[GRAVEL, 60:80, 90:130] = 0.55, 0.45  # level 0 either way: x1
    grass_prediction(settings, _media(live_server, media_id)["prediction"]["id"], probs, (h, w), GRASS)
    review = _media(live_server, media_id)["review"]
    assert review["basis"] == "probabilities" and len(review["regions"]) == 2
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, media_id)
    start = page.evaluate(VIEW)
    stage = "() => document.getElementById('stage').style.transform"
    start_transform = page.evaluate(stage)
    page.keyboard.press("n")
    page.wait_for_selector("#viewer-app[data-uncertain='1/2'][data-uncertain-source=review]")
    first = page.evaluate(VIEW)
    assert first != start
    assert page.get_attribute(".uncertain-outline", "visibility") == "visible"
    top = review["regions"][0]  # the server's first: the doubt about people
    assert page.evaluate(OUTLINE) == pytest.approx([top["x"] * w, top["y"] * h, top["w"] * w, top["h"] * h], abs=1e-6)
    assert top["x"] * w == pytest.approx(120, abs=1) and top["high_share"] == 1.0
    text = page.inner_text("#editor-msg")
    assert text.startswith("review region 1 of 2: ") and f"{round(100 * top['share'])}% of the review priority" in text
    assert f"mean confidence {round(100 * top['confidence'])}%" in text and "100% at risk level 4-5" in text
    page.wait_for_function(f"(t) => ({stage})() !== t", arg=start_transform)  # the stage moved
    _outline_centred(page)
    shot(page, "editor_uncertain.png")
    page.keyboard.press("n")
    page.wait_for_selector("#viewer-app[data-uncertain='2/2']")
    second = review["regions"][1]
    assert page.evaluate(OUTLINE) == pytest.approx([second["x"] * w, second["y"] * h, second["w"] * w,
                                                    second["h"] * h], abs=1e-6)
    assert page.evaluate(VIEW) != first
    page.keyboard.press("Shift+N")
    page.wait_for_selector("#viewer-app[data-uncertain='1/2']")
    assert page.evaluate(VIEW) == first
    page.wait_for_function("() => document.querySelector('.uncertain-outline').getAttribute('visibility') === 'hidden'")
    context.close()
    assert not problems, problems


def test_next_uncertain_region_without_probabilities_reads_the_confidence_map(browser, live_server,  # noqa: F811
                                                                              settings):
    """No stored probabilities, no review regions: 'n' falls back to the low-confidence areas of the model's
    confidence map, and says so."""
    w, h = 600, 400
    _, media_id = _upload(live_server, scene(w, h, seed=5), "unscored.png")
    grass_prediction(settings, _media(live_server, media_id)["prediction"]["id"], None, (h, w), GRASS)
    review = _media(live_server, media_id)["review"]  # the mean uncertainty alone (None: no domain check)
    assert review is None or (review["basis"] != "probabilities" and review["regions"] == [])
    context, page, problems = _context(browser, live_server, "annotator")
    _open_editor(page, media_id)
    page.keyboard.press("n")
    page.wait_for_selector("#viewer-app[data-uncertain-source=confidence]")
    count = int(page.get_attribute("#viewer-app", "data-uncertain").split("/")[1])
    assert page.inner_text("#editor-msg").startswith(f"low-confidence region 1 of {count}: mean confidence ")
    _outline_centred(page)
    print(f"\nnext-uncertain fallback: {count} regions")
    context.close()
    assert not problems, problems
