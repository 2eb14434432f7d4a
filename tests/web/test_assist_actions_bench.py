"""Smoke test of bench/bench.py's core (:func:`correct`) in the real editor on a small synthetic scene
(tiny model, real server, headless Chromium): the "truth" is the model's own prediction with one predicted
segment given another class and a missed car added, so the model-assisted segment tool can fix the segment with
one click where the polygon tool needs its outline. Both tool sets only ever raise the accuracy, and the
assisted one reaches the target in no more actions than the manual one."""

from __future__ import annotations

import cv2
import httpx
import numpy as np

from bench import assist_actions as bench
from tests.web.conftest import bearer
from tests.web.test_browser import browser, scene  # noqa: F401  (the module-scoped fixture)
from tests.web.test_labels_browser import _context, _open_editor, _upload


def _wrong_segment_truth(pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The prediction with its largest 4-connected segment of a minority class relabelled roof (or wall), and a
    30x60 car where the model saw none; (truth, the relabelled segment)."""
    values, counts = np.unique(pred, return_counts=True)
    best = None
    for c in values[np.argsort(counts)][:-1]:  # every class but the most predicted one
        _, comp, stats, _ = cv2.connectedComponentsWithStats((pred == c).astype(np.uint8), connectivity=4)
        k = 1 + int(stats[1:, 4].argmax())
        if best is None or stats[k, 4] > best[0]:
            best = (int(stats[k, 4]), comp == k, int(c))
    area, segment, cls = best
    truth = pred.copy()
    truth[segment] = 9 if cls != 9 else 10
    truth[200:230, 300:360] = 17
    return truth, segment


def test_assisted_tools_reach_the_target_in_fewer_actions(browser, live_server):  # noqa: F811
    _, media_id = _upload(live_server, scene(450, 300, seed=7), "wrong_segment.png")
    runs = {}
    with httpx.Client(base_url=live_server.url, timeout=60, headers=bearer("annotator")) as http:
        png = http.get(f"/api/media/{media_id}/data/classes.png", params={"source": "prediction"}).content
        truth, segment = _wrong_segment_truth(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED))
        assert segment.sum() > 300, int(segment.sum())
        superpixels, grabcut = bench.assist_calls(http, media_id)
        for name in ("manual", "assisted"):
            context, page, problems = _context(browser, live_server, "annotator")
            _open_editor(page, media_id)
            runs[name] = bench.correct(page, truth, bench.TOOL_SETS[name], target=0.99, cap=80, epsilon=2.0,
                                       superpixels=superpixels, grabcut=grabcut)
            labels = bench.Editor(page).read()
            context.close()
            assert not problems, problems
            r = runs[name]
            assert abs(bench.pixel_accuracy(labels, truth) - r["end"]["accuracy"]) < 1e-12  # read from the page
            accuracies = [r["start"]["accuracy"]] + [s["accuracy"] for s in r["steps"]]
            assert all(b >= a - 1e-9 for a, b in zip(accuracies, accuracies[1:])), accuracies  # never worse
            assert r["end"]["accuracy"] > r["start"]["accuracy"] + 0.005 and r["changed_per_action"] > 0
            assert r["actions"] == sum(s["cost"] for s in r["steps"]) <= 80
    manual, assisted = runs["manual"], runs["assisted"]
    assert set(manual["commands"]) == {"polygon"}
    assert assisted["commands"].get("segment", 0) >= 1
    assert assisted["actions_to_target"] is not None, assisted["steps"]
    assert manual["actions_to_target"] is None or assisted["actions_to_target"] <= manual["actions_to_target"]
    print(f"\nwrong segment of {int(segment.sum())} px: manual {manual['actions_to_target']} actions "
          f"(end {manual['end']['accuracy']:.4f}), assisted {assisted['actions_to_target']} "
          f"({assisted['commands']})")
