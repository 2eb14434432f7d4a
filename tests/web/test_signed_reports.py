"""Signed reports: the JSON report carries an Ed25519 signature of the installation's key (made once, owner-only),
a changed byte breaks it, the named sha256 values are checked against the database, and the regulator page
checks a downloaded report in Chromium."""

from __future__ import annotations

import json
import stat

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.services.signing import Signer, check_signature
from tests.web.conftest import bearer, connect, encode, synthetic_rgb, wait_job
from tests.web.test_browser import browser, log_in  # noqa: F401  (the module-scoped browser fixture)


def _report(c) -> tuple[int, dict]:
    fid = c.post("/api/flights", json={"name": "signed", "altitude_m": 30, "sensor_width_mm": 13.2,
                                       "focal_length_mm": 8.8}, headers=bearer("analyst")).json()["id"]
    (item,) = c.post(f"/api/flights/{fid}/media", headers=bearer("analyst"),
                     files=[("files", ("s.jpg", encode(synthetic_rgb()), "image/jpeg"))]).json()
    wait_job(lambda p: c.get(p, headers=bearer("analyst")), item["prediction"]["job"]["id"])
    return fid, c.get(f"/api/flights/{fid}/report.json", headers=bearer("regulator")).json()


def test_signature_round_trip_and_a_changed_byte(settings):
    with TestClient(create_app(settings)) as c:
        _, report = _report(c)
        key = c.get("/api/signing-key", headers=bearer("regulator")).json()
        sig = report["signature"]
        assert sig["algorithm"] == "Ed25519" and sig["public_key"] == key["public_key"]
        assert check_signature(report, key["public_key"]) is None
        ok = c.post("/api/reports/verify", json=report, headers=bearer("regulator")).json()
        assert ok["valid"] and ok["signature_valid"] and ok["hashes_checked"] >= 6 and not ok["hash_mismatches"]
        changed = json.loads(json.dumps(report))
        changed["media"][0]["level_shares"][0]["share"] += 0.01  # one figure changed after signing
        bad = c.post("/api/reports/verify", json=changed, headers=bearer("regulator")).json()
        assert not bad["valid"] and "changed after signing" in bad["signature_problem"]
        assert c.post("/api/reports/verify", json=report, headers=bearer("annotator")).status_code == 403
    path = settings.data_dir / "signing" / "ed25519.pem"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert Signer(settings.data_dir / "signing").public_key == key["public_key"]  # the same key at every start


def test_hashes_are_checked_against_the_database(settings):
    with TestClient(create_app(settings)) as c:
        _, report = _report(c)
        media_id = report["media"][0]["id"]
        with connect(settings) as conn:
            from sqlalchemy import text

            conn.execute(text("UPDATE media SET sha256 = :s WHERE id = :i"), {"s": "0" * 64, "i": media_id})
            conn.commit()
        r = c.post("/api/reports/verify", json=report, headers=bearer("regulator")).json()
        assert r["signature_valid"] and not r["valid"]
        assert any(m.startswith(f"media {media_id} (s.jpg)") for m in r["hash_mismatches"])


@pytest.mark.pdf
def test_the_regulator_page_checks_a_report(browser, live_server, tmp_path):  # noqa: F811
    import httpx

    with httpx.Client(base_url=live_server.url, timeout=60) as c:
        fid, report = _report(c)
        pdf = c.get(f"/api/flights/{fid}/report.pdf", headers=bearer("regulator")).content
        (tmp_path / "report.pdf").write_bytes(pdf)
    good, bad = tmp_path / "report.json", tmp_path / "changed.json"
    good.write_text(json.dumps(report))
    report["flight"]["name"] = "renamed afterwards"
    bad.write_text(json.dumps(report))
    context = browser.new_context(base_url=live_server.url)
    page = context.new_page()
    log_in(page, "regulator")
    page.click("#nav-regulator")
    page.wait_for_selector("#verify-app[data-ready=true]")  # its script has bound the file input
    assert len(page.inner_text("#public-key")) == 44
    page.set_input_files("#verify-file", str(good))
    page.wait_for_selector("#verify-verdict")
    page.wait_for_selector("#verify-verdict.ok")
    assert "valid. The signature holds" in page.inner_text("#verify-verdict")
    page.set_input_files("#verify-file", str(bad))
    page.wait_for_selector("#verify-verdict.error")
    assert "changed after signing" in page.inner_text("#verify-result")
    page.set_input_files("#verify-file", str(tmp_path / "report.pdf"))  # a PDF: its embedded report and its issue
    page.wait_for_selector("#verify-verdict.ok:has-text('report.pdf')")
    assert "This exact PDF was issued here" in page.inner_text("#verify-verdict")
    context.close()


@pytest.mark.parametrize("fmt", ["html"])
def test_the_html_report_names_its_signature(settings, fmt):
    with TestClient(create_app(settings)) as c:
        fid, report = _report(c)
        html = c.get(f"/api/flights/{fid}/report.{fmt}", headers=bearer("regulator")).text
        assert report["signature"]["key_fingerprint"] in html and "Ed25519" in html


@pytest.mark.pdf
def test_a_report_pdf_is_checked_by_its_embedded_signed_json_and_its_issue_record(settings):
    from app.reporting.received import report_from_pdf

    with TestClient(create_app(settings)) as c:
        fid, _ = _report(c)
        pdf = c.get(f"/api/flights/{fid}/report.pdf", headers=bearer("regulator")).content
        inner = report_from_pdf(pdf)
        assert inner["flight"]["id"] == fid and check_signature(
            inner, c.get("/api/signing-key", headers=bearer("regulator")).json()["public_key"]) is None
        verify = lambda body: c.post("/api/reports/verify-pdf", content=body,  # noqa: E731
                                     headers=bearer("regulator") | {"content-type": "application/pdf"})
        ok = verify(pdf).json()
        assert ok["valid"] and ok["signature_valid"] and ok["issued"]["actor"] == "regulator", ok
        assert ok["issued"]["flight_id"] == fid and ok["hashes_checked"] >= 6
        # one changed byte in the page content (not the embedded JSON): the file was not issued here
        at = pdf.index(b"stream") + 40
        changed = pdf[:at] + bytes([pdf[at] ^ 0x01]) + pdf[at + 1:]
        r = verify(changed)
        if r.status_code == 200:  # still readable: its embedded report holds, the file is unknown
            bad = r.json()
            assert not bad["valid"] and bad["issued"] is None
        else:
            assert r.status_code == 422
        r = verify(b"%PDF-1.4 not really")
        assert r.status_code == 422 and "PDF" in r.json()["detail"]
        html_pdf = verify(b"<html></html>")
        assert html_pdf.status_code == 422
        assert verify(pdf).status_code == 200 and c.post(
            "/api/reports/verify-pdf", content=pdf, headers=bearer("annotator") | {"content-type": "application/pdf"}
        ).status_code == 403
