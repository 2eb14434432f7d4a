"""The evidence report as a regulator reads it (issues 16 and 18): the PDF holds every column (reviewer comments,
file names, whole sha256 values), the SORA 2.5-structured mitigation sections (M1(A), M1(B)/M1(C), emergency
landing) with integrity and assurance, a video's timeline and people over time; the HTML's tables fit the
viewport in Chromium; a signed report with all of this still verifies. Real SQLite, the real (tiny) ONNX model,
the shared nadir video with a few sampled frames."""

from __future__ import annotations

import base64
import json
import re
import subprocess

import numpy as np
import pytest

from app.risk.render import encode_png
from app.risk.taxonomy import CLASS_NAMES, PERSON_CLASS_ID
from tests.conftest import SHARED, need_program, need_shared
from tests.web.conftest import bearer, encode, synthetic_rgb, wait_job
from tests.web.test_reports import browser  # noqa: F401  (the module-scoped Chromium fixture)

VIDEO = SHARED / "data" / "video" / "nadir_junction.mp4"
ROOF = CLASS_NAMES.index("roof")
GRASS = CLASS_NAMES.index("grass")
COMMENT = "Roof edge traced again along the north wall; people near the gate kept as level 5."
REJECT = "The car park on the left is painted as grass: redo it please."
LONG_NAME = "survey-2026-12-17_field-north-east-corner_dji-mavic3-enterprise_0001_visible-light.jpg"


def _pdf_text(pdf: bytes, tmp_path) -> str:
    need_program("pdftotext")
    path = tmp_path / "r.pdf"
    path.write_bytes(pdf)
    # -raw: the content stream's order, in which WeasyPrint draws a table cell by cell (a wrapped cell stays whole)
    return subprocess.run(["pdftotext", "-raw", str(path), "-"], capture_output=True, text=True, check=True).stdout


def _flat(text: str) -> str:
    return "".join(text.split())


def _words(text: str) -> str:
    return " ".join(text.split())


def _label(c, mid: int, pid: int, ids: np.ndarray, decision: str, comment: str) -> dict:
    label = c.post(f"/api/media/{mid}/labels", data={"parent": f"prediction:{pid}"}, headers=bearer("annotator"),
                   files={"mask": ("m.png", encode_png(ids), "image/png")})
    assert label.status_code in (200, 201), label.text
    lid = label.json()["id"]
    assert c.post(f"/api/labels/{lid}/submit", headers=bearer("annotator")).status_code == 200
    r = c.post(f"/api/labels/{lid}/review",  # a label of every pixel: the reviewer certifies all of it
               json={"decision": decision, "comment": comment, "certify": decision == "accept"},
               headers=bearer("analyst"))
    assert r.status_code == 200, r.text
    return r.json()


def _reviewed_flight(c, video: bool) -> dict:
    """A scaled flight (15 cm/px) with two images, one accepted correction (half roof, a person) with a comment,
    one rejected, and (``video``) the shared video analysed on a few frames."""
    fid = c.post("/api/flights", json={"name": "Evidence flight", "altitude_m": 30, "sensor_width_mm": 13.2,
                                       "focal_length_mm": 8.8}, headers=bearer("analyst")).json()["id"]
    files = [(LONG_NAME, encode(synthetic_rgb(300, 200)), "image/jpeg"),
             ("b.jpg", encode(synthetic_rgb(300, 200)[:, ::-1].copy()), "image/jpeg")]
    items = c.post(f"/api/flights/{fid}/media", files=[("files", f) for f in files], headers=bearer("analyst")).json()
    for it in items:
        job = wait_job(lambda p: c.get(p, headers=bearer("analyst")), it["prediction"]["job"]["id"])
        assert job["status"] == "done", job
    ids = np.full((200, 300), GRASS, np.uint8)
    ids[:, 150:] = ROOF  # half the ground is structure
    ids[20:40, 20:40] = PERSON_CLASS_ID  # 3 m x 3 m at 15 cm/px: one person region
    accepted = _label(c, items[0]["id"], items[0]["prediction"]["id"], ids, "accept", COMMENT)
    rejected = _label(c, items[1]["id"], items[1]["prediction"]["id"], np.full((200, 300), GRASS, np.uint8),
                      "reject", REJECT)
    out = {"fid": fid, "images": items, "ids": ids, "accepted": accepted, "rejected": rejected, "video": None}
    if video:
        need_shared(VIDEO)
        opts = {"rate_fps": 2, "start_s": 0, "end_s": 1.0, "window": 0}  # 2-3 frames of 1920x1080
        (v,) = c.post(f"/api/flights/{fid}/media", headers=bearer("analyst"), data={"video": json.dumps(opts)},
                      files=[("files", ("nadir_junction.mp4", VIDEO.read_bytes(), "video/mp4"))]).json()
        job = wait_job(lambda p: c.get(p, headers=bearer("analyst")), v["prediction"]["job"]["id"], timeout=300)
        assert job["status"] == "done", job
        out["video"] = v
    return out


@pytest.mark.pdf
@pytest.mark.video
def test_pdf_is_complete_with_sora_sections_and_the_video(client, tmp_path):
    pytest.importorskip("weasyprint")
    f = _reviewed_flight(client, video=True)
    fid, (img, other), vid = f["fid"], f["images"], f["video"]
    rep = client.get(f"/api/flights/{fid}/report.json", headers=bearer("regulator")).json()

    # M1(A): the accepted correction is the map of record: exactly half roof, one person, no assembly
    sora = rep["sora"]
    assert "not a GRC or SAIL determination" in sora["note"]
    maps = {m["media_id"]: m for m in sora["m1a"]["integrity"]["maps"]}
    assert maps[img["id"]]["structure_share"] == pytest.approx(0.5)
    assert maps[img["id"]]["open_share"] == pytest.approx(0.5)
    assert maps[img["id"]]["ground_m2"] == pytest.approx(300 * 200 * 0.15 ** 2)
    assert maps[img["id"]]["people"] == 1 and not maps[img["id"]]["assembly"]["flagged"]
    assert maps[vid["id"]]["kind"] == "video"
    flight = sora["m1a"]["integrity"]["flight"]
    assert flight["weighting"] == "ground area" and 0 <= flight["structure_share"] <= 1
    sign = sora["m1a"]["assurance"]["sign_off"]
    assert [(s["media_id"], s["reviewer"], s["comment"]) for s in sign["accepted"]] == [(img["id"], "analyst", COMMENT)]
    assert "b.jpg" in sign["unreviewed"] and "nadir_junction.mp4" in sign["unreviewed"]
    method = sora["m1a"]["assurance"]["method"]
    assert method["risk_table"]["levels_sha256"] == rep["risk_table"]["levels_sha256"]
    assert method["decision_rule"]["sha256"] == rep["decision_rule"]["sha256"]
    assert method["models"][0]["sha256"] == rep["model_card"]["sha256"]
    assert [c["name"] for c in sora["m1a"]["assurance"]["validation"]["classes"]] == ["roof", "person"]
    # M1(B)/M1(C): per image when and where; the video over time
    obs = {m["media_id"]: m for m in sora["m1bc"]["integrity"]["images"]}
    assert obs[img["id"]]["people"] == 1 and obs[img["id"]]["footprint_m"] == pytest.approx([45.0, 30.0])
    (vobs,) = sora["m1bc"]["integrity"]["videos"]
    assert vobs["media_id"] == vid["id"] and vobs["frames"] >= 2 and vobs["t_first"] == 0
    # emergency landing: the zones of the image sections, with the rule
    landing = {m["media_id"]: m for m in sora["landing"]["integrity"]["images"]}
    assert set(landing) == {img["id"], other["id"]}
    media = {m["id"]: m for m in rep["media"]}
    assert [(z["x"], z["y"]) for z in landing[img["id"]]["zones"]] == [
        (z["x"], z["y"]) for z in media[img["id"]]["landing_zones"]]
    assert "decision rule" in sora["landing"]["integrity"]["decision_rule"]
    # the video's timeline: every sampled frame, its max level and level shares, and a PNG plot
    video = media[vid["id"]]["video"]
    assert video["status"] == "done" and video["frames_done"] == len(video["frames"]) >= 2
    for fr in video["frames"]:
        assert 0 <= fr["max_level"] <= 5 and sum(fr["level_shares"]) == pytest.approx(1, abs=1e-4)
        assert fr["people"] is not None
    assert video["summary"]["frames"] == len(video["frames"])
    assert video["summary"]["max_level"] == max(fr["max_level"] for fr in video["frames"])
    assert base64.b64decode(video["plot"].split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    # the model card as a few rows, not the training dict
    assert any(row["label"] == "Data" for row in rep["model_card"]["training_summary"])

    pdf = client.get(f"/api/flights/{fid}/report.pdf", headers=bearer("regulator"))
    assert pdf.status_code == 200
    text = _pdf_text(pdf.content, tmp_path)
    flat, words = _flat(text), _words(text)
    assert _flat(COMMENT) in flat and _flat(REJECT) in flat  # the review table keeps its comment column
    assert _flat(LONG_NAME) in flat and "b.jpg" in flat  # and its file names
    corrections = rep["corrections"]
    assert corrections and all(c["mask_sha256"] in flat for c in corrections)  # whole 64-hex values
    hashes = [m["sha256"] for m in rep["media"]] + [rep["model_card"]["sha256"]]
    assert all(re.fullmatch(r"[0-9a-f]{64}", h) and h in flat for h in hashes)
    for heading in ("SORA 2.5 mitigation evidence", "M1(A) Sheltering: supporting evidence",
                    "M1(B)/M1(C) Operational restrictions and ground observation: supporting evidence",
                    "Emergency landing: supporting evidence", "Open-air assembly check"):
        assert heading in words, heading
    assert words.count("Reviewer sign-off") == 3 and words.count("Integrity") >= 3
    assert "Video analysis run" in words and "Mean over frames" in words
    assert "No finished prediction" not in words
    assert "corrects_prediction" not in text and "changed_share" not in text and "'history'" not in text
    assert not re.search(r"\d\.\d{6,}", text), re.search(r".{40}\d\.\d{6,}.{20}", text)  # no raw floats
    pages = text.rstrip("\f").split("\f")
    assert len(_words(pages[-1])) > 30, pages[-1]  # the last page holds more than the page footer

    html = client.get(f"/api/flights/{fid}/report.html", headers=bearer("regulator")).text
    assert f'id="video-{vid["id"]}"' in html and video["plot"] in html
    verified = client.post("/api/reports/verify", json=rep, headers=bearer("regulator")).json()
    assert verified["valid"], verified


def test_html_report_tables_fit_the_viewport(browser, live_server, http):  # noqa: F811
    f = _reviewed_flight(http, video=False)
    for width in (1200, 800):
        context = browser.new_context(viewport={"width": width, "height": 900}, base_url=live_server.url,
                                      extra_http_headers=bearer("regulator"))
        page = context.new_page()
        page.goto(f"/api/flights/{f['fid']}/report.html")
        assert page.locator("#review-table td.comment").all_inner_texts() == [COMMENT, REJECT]
        assert page.locator("#corrections-table tr.correction").count() == 2
        overflow = page.evaluate("""() => ({doc: document.documentElement.scrollWidth, view: innerWidth,
            tables: [...document.querySelectorAll('table')].filter(t => t.getBoundingClientRect().right > innerWidth)
                     .map(t => t.id || t.className)})""")
        context.close()
        assert overflow["doc"] <= overflow["view"] and overflow["tables"] == [], (width, overflow)


@pytest.mark.pdf
def test_report_of_a_flight_without_reviews_or_scale(client, tmp_path):
    """No ground scale and no review: the sections say so instead of showing figures they do not have."""
    pytest.importorskip("weasyprint")
    fid = client.post("/api/flights", json={"name": "bare"}).json()["id"]
    (item,) = client.post(f"/api/flights/{fid}/media",
                          files=[("files", ("x.jpg", encode(synthetic_rgb()), "image/jpeg"))]).json()
    wait_job(client.get, item["prediction"]["job"]["id"])
    rep = client.get(f"/api/flights/{fid}/report.json").json()
    sora = rep["sora"]
    assert sora["m1a"]["integrity"]["flight"]["weighting"] == "pixels"
    assert sora["m1bc"]["integrity"]["images"][0]["footprint_m"] is None
    assert sora["m1bc"]["integrity"]["totals"]["area_m2"] is None
    assert sora["landing"]["assurance"]["sign_off"] == {"accepted": [], "unreviewed": ["x.jpg"]}
    words = _words(_pdf_text(client.get(f"/api/flights/{fid}/report.pdf").content, tmp_path))
    assert "no accepted review" in words and "no ground scale" in words
