"""Issue 35 (2) and its LOW verify items: a report sent back for checking is bounded before it is parsed. A PDF whose
embedded report.json inflates past the largest report (or holds millions of JSON members), a JSON body of millions
of members: 413 with the server's RSS (a real uvicorn on loopback, in this process) barely moved; duplicate keys,
a bogus /Encrypt, a non-object signature: 422 or a plain verdict, never a 500; signed_sha256 only when the
signature holds."""

from __future__ import annotations

import json
import os
import threading
import time
import zlib
from contextlib import contextmanager

import httpx
import pytest

from app.reporting.received import MAX_REPORT_ITEMS, REPORT_BYTES
from tests.web.conftest import bearer

PAGE = os.sysconf("SC_PAGE_SIZE")


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


@contextmanager
def peak_rss_rise():
    """``rise[0]``: how far this process's RSS rose above its start while the block ran (sampled every 5 ms)."""
    rise, done = [0], threading.Event()
    start = _rss()

    def sample():
        while not done.is_set():
            rise[0] = max(rise[0], _rss() - start)
            time.sleep(0.005)

    t = threading.Thread(target=sample)
    t.start()
    try:
        yield rise
    finally:
        done.set()
        t.join()


def pdf_with(stream_dict: bytes, stream: bytes, catalog_extra: bytes = b"", trailer_extra: bytes = b"") -> bytes:
    """A one-page PDF carrying ``stream`` (its dictionary ``stream_dict``) as the embedded file report.json."""
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R /Names << /EmbeddedFiles << /Names [(report.json) 4 0 R] >> >> "
        + catalog_extra + b">>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        b"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 10 10] >>",
        b"<< /Type /Filespec /F (report.json) /EF << /F 5 0 R >> >>",
        b"<< /Type /EmbeddedFile " + stream_dict + b" /Length " + str(len(stream)).encode() + b" >>\nstream\n"
        + stream + b"\nendstream",
    ]
    out, offsets = bytearray(b"%PDF-1.7\n"), []
    for i, body in enumerate(objects, 1):
        offsets.append(len(out))
        out += f"{i} 0 obj\n".encode() + body + b"\nendobj\n"
    xref = len(out)
    out += f"xref\n0 {len(objects) + 1}\n0000000000 65535 f \n".encode()
    out += b"".join(f"{o:010d} 00000 n \n".encode() for o in offsets)
    out += f"trailer\n<< /Size {len(objects) + 1} /Root 1 0 R ".encode() + trailer_extra
    out += f">>\nstartxref\n{xref}\n%%EOF\n".encode()
    return bytes(out)


def flate_pdf(data: bytes) -> bytes:
    return pdf_with(b"/Filter /FlateDecode", zlib.compress(data, 9))


@pytest.fixture
def verify(live_server):
    with httpx.Client(base_url=live_server.url, timeout=120, headers=bearer("regulator")) as c:
        def post(body: bytes, pdf: bool = True):
            return c.post("/api/reports/verify-pdf" if pdf else "/api/reports/verify", content=body,
                          headers={"content-type": "application/pdf" if pdf else "application/json"})
        yield post


def test_a_pdf_whose_report_inflates_past_the_largest_report_is_refused_while_inflating(verify):
    bomb = flate_pdf(b'{"pad": "' + b"0" * (REPORT_BYTES + 8 * 1024 * 1024) + b'"}')
    assert len(bomb) < 200_000
    with peak_rss_rise() as rise:
        answers = []
        threads = [threading.Thread(target=lambda: answers.append(verify(bomb))) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert [r.status_code for r in answers] == [413] * 3, [r.text for r in answers]
    assert "inflates to more than 64 MiB" in answers[0].json()["detail"]
    print(f"\n3 PDF bombs at once: RSS +{rise[0] / 2**20:.0f} MiB")
    assert rise[0] < 3 * REPORT_BYTES + 128 * 2**20  # each stops at the bound (pypdf's get_data: ~5x that)


def test_reports_of_millions_of_members_are_refused_before_parsing(verify):
    members = b"[" + b"{}," * (MAX_REPORT_ITEMS + 1000) + b"{}]"
    with peak_rss_rise() as rise:
        pdf = verify(flate_pdf(b'{"x": ' + members + b"}"))
        body = verify(b'{"x": ' + members + b"}", pdf=False)
    assert pdf.status_code == 413 and body.status_code == 413, (pdf.text, body.text)
    assert "JSON members" in body.json()["detail"]
    print(f"\n{MAX_REPORT_ITEMS} members as PDF and JSON: RSS +{rise[0] / 2**20:.0f} MiB")
    assert rise[0] < 64 * 2**20  # parsed, a million dicts alone would be about 100 MiB


def test_malformed_reports_get_a_4xx_or_a_plain_verdict(verify):
    dup = verify(b'{"flight": {"id": 1}, "flight": {"id": 2}}', pdf=False)
    assert dup.status_code == 422 and "'flight' twice" in dup.json()["detail"]
    five = verify(b'{"signature": 5}', pdf=False)
    assert five.status_code == 200 and not five.json()["valid"] and five.json()["signed_sha256"] is None
    claimed = verify(b'{"signature": {"algorithm": "Ed25519", "signed_sha256": "ab" }}', pdf=False).json()
    assert not claimed["signature_valid"] and claimed["signed_sha256"] is None  # an unverified claim is not echoed
    odd = verify(b'{"media": [5, {"prediction": 3}], "risk_table": [], "decision_rule": {"name": 5}, '
                 b'"audit_chain": {"head_id": "x"}}', pdf=False)
    assert odd.status_code == 200 and odd.json()["hashes_checked"] == 0
    huge = 2 ** 70  # past SQLite's integers: a plain mismatch, not an overflow's 500
    far = verify(json.dumps({"media": [{"id": huge, "sha256": "ab", "prediction": {"id": -huge, "mask_sha256": "cd"},
                                        "orthomosaic": {"run": {"prediction_id": huge}}}],
                             "risk_table": {"id": huge, "levels_sha256": "ef"},
                             "audit_chain": {"head_id": huge, "head_hash": "01"}}).encode(), pdf=False)
    assert far.status_code == 200, far.text
    assert far.json()["hashes_checked"] == 4 and len(far.json()["hash_mismatches"]) == 4
    assert verify(b"[1, 2]", pdf=False).status_code == 422
    assert verify(b"{not json", pdf=False).status_code == 422
    report = b'{"flight": {"id": 1}}'
    assert verify(flate_pdf(report)).status_code == 200  # a readable PDF: its report is checked (and not valid)
    encrypted = pdf_with(b"/Filter /FlateDecode", zlib.compress(report),
                         trailer_extra=b"/Encrypt << /Filter /Standard /V 9 /R 9 /O (x) /U (y) /P -1 >> ")
    r = verify(encrypted)
    assert r.status_code == 422, r.text
    other_filter = verify(pdf_with(b"/Filter /LZWDecode", b"\x80\x0b\x60\x50"))
    assert other_filter.status_code == 422 and "encoded as" in other_filter.json()["detail"]
    assert verify(pdf_with(b"/Filter /FlateDecode", b"not zlib at all")).status_code == 422
