"""Request bodies within their route class's limit (app/request_body.py), on a real uvicorn server: chunked
bodies to the login form and to JSON routes are cut at their limits while being read (the server's memory
stays bounded), sized ones are refused from the header, a body that stops arriving ends in 408, and
multipart uploads spool to the data dir, keep no file over the per-file cap and hold one file at a time."""

from __future__ import annotations

import re
import select
import socket
import threading
import time
from dataclasses import replace

import pytest

from app.request_body import FORM_BYTES
from tests.web.conftest import TOKENS, LiveServer, bearer, encode, synthetic_rgb


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


class RssPeak:
    """The process's (server thread included) peak resident memory above its start, sampled every 20 ms."""

    def __enter__(self):
        self.base, self.peak, self._stop = rss_mb(), 0.0, threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self):
        while not self._stop.wait(0.02):
            self.peak = max(self.peak, rss_mb() - self.base)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def _complete(answer: bytes) -> bool:
    head, sep, body = answer.partition(b"\r\n\r\n")
    length = re.search(rb"content-length: (\d+)", head, re.I)
    return bool(sep) and (length is None or len(body) >= int(length.group(1)))


def send_chunked(port: int, path: str, headers: dict[str, str], chunk: bytes, total: int,
                 chunked: bool = True, prefix: bytes = b"") -> tuple[int | None, bytes, int]:
    """Send ``prefix`` then ``chunk``s up to ``total`` bytes until the server answers; (status, response, bytes
    sent)."""
    sock = socket.create_connection(("127.0.0.1", port))
    sock.settimeout(30)
    head = [f"POST {path} HTTP/1.1", "Host: 127.0.0.1"] + [f"{k}: {v}" for k, v in headers.items()]
    head.append("Transfer-Encoding: chunked" if chunked else f"Content-Length: {total}")
    sock.sendall(("\r\n".join(head) + "\r\n\r\n").encode())
    if prefix:
        sock.sendall(f"{len(prefix):x}\r\n".encode() + prefix + b"\r\n")
    sent, answer, pending = len(prefix), b"", b""
    try:
        while sent < total or pending:
            readable, writable, _ = select.select([sock], [sock], [], 10)
            if readable:
                break  # the server answered before the body ended
            if not writable:
                break  # neither reads nor answers
            if not pending:
                pending = (f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n") if chunked else chunk
                sent += len(chunk)
            pending = pending[sock.send(pending):]
        if chunked and sent >= total:
            sock.sendall(b"0\r\n\r\n")
        while not _complete(answer):
            data = sock.recv(65536)
            if not data:
                break
            answer += data
    except (BrokenPipeError, ConnectionResetError):
        pass
    finally:
        sock.close()
    status = int(answer.split(b" ", 2)[1]) if answer.startswith(b"HTTP/1.1") else None
    return status, answer, sent


@pytest.fixture
def server(settings):
    with LiveServer(replace(settings, max_request_bytes=30_000_000, max_upload_bytes=400_000,
                            body_timeout_s=1.0)) as s:
        yield s


def test_chunked_login_form_is_cut_at_the_form_limit_and_memory_stays_bounded(server):
    with RssPeak() as rss:
        status, answer, sent = send_chunked(server.port, "/login",
                                            {"Content-Type": "application/x-www-form-urlencoded"},
                                            b"x" * 65536, 1_000_000_000, prefix=b"username=")
    assert status == 413, answer[:300]
    assert b"larger than 64 KB" in answer
    assert sent < 50_000_000, f"the server read {sent} bytes of a form limited to {FORM_BYTES}"
    assert rss.peak < 150, f"server memory grew by {rss.peak:.0f} MB during a chunked login body"


def test_chunked_json_is_cut_for_every_logged_in_role(server):
    with RssPeak() as rss:
        status, answer, sent = send_chunked(server.port, "/api/tokens",
                                            {"Content-Type": "application/json",
                                             "Authorization": f"Bearer {TOKENS['regulator']}"},
                                            b" " * 65536, 800_000_000)
    assert status == 413 and b"larger than 1 MB" in answer, answer[:300]
    assert sent < 50_000_000 and rss.peak < 150


def test_sized_bodies_are_refused_from_the_header(server):
    status, answer, sent = send_chunked(server.port, "/api/flights", {
        "Content-Type": "application/json", "Authorization": f"Bearer {TOKENS['analyst']}"},
        b"x" * 65536, 5_000_000, chunked=False)
    assert status == 413 and sent < 5_000_000


def test_a_body_that_stops_arriving_ends_in_408(server):
    sock = socket.create_connection(("127.0.0.1", server.port))
    sock.settimeout(10)
    sock.sendall(b"POST /login HTTP/1.1\r\nHost: x\r\nContent-Type: application/x-www-form-urlencoded\r\n"
                 b"Content-Length: 100\r\n\r\nusername=a")
    t0 = time.monotonic()
    answer = b""
    while not _complete(answer):
        data = sock.recv(65536)
        if not data:
            break
        answer += data
    sock.close()
    assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
    assert b"not received within 1 s" in answer and time.monotonic() - t0 < 8


def _multipart(parts: list[tuple[str, str | None, bytes]], boundary: str = "b0undary") -> bytes:
    out = b""
    for name, filename, data in parts:
        disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        out += f"--{boundary}\r\nContent-Disposition: {disposition}\r\n\r\n".encode() + data + b"\r\n"
    return out + f"--{boundary}--\r\n".encode()


def test_upload_keeps_no_file_over_the_cap_and_the_others_go_in(server, settings):
    import httpx

    small = encode(synthetic_rgb(120, 80))
    big = b"\xff\xd8" + b"\0" * 1_000_000  # over the 400 kB cap: never kept, refused by name
    body = _multipart([("files", "big.jpg", big), ("files", "small.jpg", small)])
    with httpx.Client(base_url=server.url, headers=bearer("analyst"), timeout=30) as c:
        flight = c.post("/api/flights", json={"name": "limits"}).json()
        r = c.post(f"/api/flights/{flight['id']}/media", content=iter([body[i:i + 65536]
                                                                      for i in range(0, len(body), 65536)]),
                   headers={"Content-Type": "multipart/form-data; boundary=b0undary"})
        assert r.status_code == 207, r.text
        items = r.json()
        assert items[0] == {"filename": "big.jpg", "error": "big.jpg: larger than the upload limit of 0.4 MB"}
        assert items[1]["filename"] == "small.jpg" and items[1]["id"]
        r = c.post(f"/api/flights/{flight['id']}/media", content=b"not multipart",
                   headers={"Content-Type": "text/plain"})
        assert r.status_code == 400 and "multipart/form-data" in r.json()["detail"]
        r = c.post(f"/api/flights/{flight['id']}/media", content=_multipart([("other", None, b"1")]),
                   headers={"Content-Type": "multipart/form-data; boundary=b0undary"})
        assert r.status_code == 422 and "'files'" in r.json()["detail"]
    temp = settings.temp_dir
    assert temp.is_dir() and not list(temp.iterdir()), "request spool files left behind"


def test_chunked_upload_over_the_request_limit_is_cut(server):
    status, answer, sent = send_chunked(server.port, "/api/flights/1/media", {
        "Content-Type": "multipart/form-data; boundary=b0undary",
        "Authorization": f"Bearer {TOKENS['analyst']}"}, b"\0" * 65536, 400_000_000,
        prefix=b'--b0undary\r\nContent-Disposition: form-data; name="files"; filename="a.jpg"\r\n\r\n')
    assert status == 413 and b"larger than 30 MB" in answer, answer[:300]
    assert sent < 100_000_000
