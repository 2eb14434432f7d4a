"""The report's video section shows key frames with their risk layers (issue 38): the first frame, the first at
the run's highest level, the one with the most people and the last, each as the frame under its risk layer and
under the run's remembered risk, as JPEGs in the JSON, the HTML and the PDF. Real app (TestClient), real SQLite
file, the tiny real ONNX model, a synthetic clip analysed at 4 frames/s with memory."""

from __future__ import annotations

import base64
import io

import cv2
import numpy as np
import pytest

from app.services.report_images import KEY_FRAME_SIDE, pick
from tests.web.conftest import bearer
from tests.web.test_frame_corrections import processed_video
from tests.web.test_labels_api import api, as_  # noqa: F401  (the fixture)


def test_key_frames_are_the_first_the_highest_the_most_people_and_the_last():
    rows = [{"max_level": 1, "people": 0}, {"max_level": 4, "people": 1}, {"max_level": 4, "people": 3},
            {"max_level": 2, "people": 3}, {"max_level": 1, "people": 0}]
    assert pick(rows) == [(0, ["first sampled frame"]), (1, ["first at the run's highest level, 4"]),
                          (2, ["most people (3)"]), (4, ["last sampled frame"])]
    assert pick([{"max_level": 5, "people": None}]) == [
        (0, ["first sampled frame", "first at the run's highest level, 5", "last sampled frame"])]
    assert pick([]) == []


def _jpeg(uri: str) -> np.ndarray:
    head, data = uri.split(",", 1)
    assert head == "data:image/jpeg;base64"
    return cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)


@pytest.mark.video
@pytest.mark.pdf
def test_the_video_section_carries_its_key_frames_in_json_html_and_pdf(api, tmp_path):  # noqa: F811
    pypdf = pytest.importorskip("pypdf")
    pytest.importorskip("weasyprint")
    get = lambda path, **kw: api.get(path, **as_("analyst"), **kw)  # noqa: E731
    post = lambda path, **kw: api.post(path, **as_("analyst"), **kw)  # noqa: E731
    flight, video_id, frames = processed_video(get, post, tmp_path)
    report = get(f"/api/flights/{flight}/report.json").json()
    (item,) = report["media"]
    video = item["video"]
    keys = video["key_frames"]
    picked = pick(video["frames"])
    assert [k["position"] for k in keys] == [video["frames"][i]["position"] for i, _ in picked]
    assert [k["why"] for k in keys] == [why for _, why in picked] and keys[0]["why"][0] == "first sampled frame"
    for k in keys:
        frame = next(f for f in frames if f["position"] == k["position"])
        assert (k["index"], k["t_s"], k["media_id"]) == (frame["index"], frame["t_s"], frame["media_id"])
        risk, remembered = _jpeg(k["risk"]), _jpeg(k["remembered"])  # the run has memory (window 3)
        assert risk.shape == remembered.shape == (120, 160, 3) and max(risk.shape) <= KEY_FRAME_SIDE
        assert not np.array_equal(risk, remembered) or k["max_level"] == k["remembered_max"]

    html = api.get(f"/api/flights/{flight}/report.html", **as_("regulator")).text
    assert f'id="key-frames-{video_id}"' in html
    assert all(k["risk"] in html and k["remembered"] in html for k in keys)
    assert html.count('class="key-frame"') == len(keys) and "first sampled frame" in html

    pdf = api.get(f"/api/flights/{flight}/report.pdf", headers=bearer("regulator"))
    assert pdf.status_code == 200
    shown = sum(len(page.images) for page in pypdf.PdfReader(io.BytesIO(pdf.content)).pages)
    assert shown >= 1 + 2 * len(keys)  # the timeline plot and each key frame's two images
