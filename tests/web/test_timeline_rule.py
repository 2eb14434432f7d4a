"""The timeline under the viewer's selectors (issue 33, item 5): a video frame's risk layer, its shares on the
timeline and its readout data are one map under any decision rule and safety buffers. Real SQLite, the tiny
real model, a real encoded clip."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.risk import render
from app.risk.maps import level_shares, uncertain_share
from tests.web.conftest import wait_job
from tests.web.test_video_api import clip, new_flight, upload, vclient  # noqa: F401  (fixtures)


def _png(client, url: str) -> np.ndarray:
    r = client.get(url)
    assert r.status_code == 200, r.text
    return cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)


@pytest.mark.parametrize("query", ["rule=argmax&buffers=none", "rule=conservative&buffers=none", ""])
def test_frame_layer_shares_and_readout_agree_under_the_selected_rule(vclient, clip, query):  # noqa: F811
    fid = new_flight(vclient)
    (item,) = upload(vclient, fid, [("t.mp4", clip, "video/mp4")], {"rate_fps": 2, "window": 0}).json()
    assert wait_job(vclient.get, item["prediction"]["job"]["id"])["status"] == "done"
    tl = vclient.get(f"/api/media/{item['id']}/timeline.json?{query}").json()
    frame = tl["frames"][0]
    common = f"size=1024&source=prediction&p={frame['frame_prediction_id']}&table={tl['table_id']}&{query}"
    data = _png(vclient, f"/api/media/{frame['media_id']}/data/risk.png?{common}")  # what the readout samples
    assert frame["level_shares"] == pytest.approx(level_shares(data), abs=1e-9)  # the timeline's shares
    assert frame["uncertain_share"] == pytest.approx(uncertain_share(data), abs=1e-9)
    layer = _png(vclient, f"/api/media/{frame['media_id']}/layers/risk.png?{common}")  # what the page draws
    assert np.array_equal(cv2.cvtColor(layer, cv2.COLOR_BGR2RGB), render.colorize_levels(data))
    if query.startswith("rule=argmax"):
        assert frame["shares_rule"].startswith("argmax") and frame["uncertain_share"] == 0
    else:
        assert frame["shares_rule"].startswith("conservative v")
