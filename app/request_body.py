"""Request bodies read within limits, whatever the client declares.

* :func:`body_limit`: the largest body of a route class: uploads (all files together:
  ``max_request_bytes``), label masks (``MASK_BYTES`` plus form fields), reports sent back for checking
  (``REPORT_BYTES``), url-encoded forms such as
  ``POST /login`` (``FORM_BYTES``) and everything else, JSON (``max_json_bytes``).
* :class:`LimitedReceive`: wraps the ASGI ``receive`` so that the limit holds while the body is read, for
  chunked and sized bodies alike, and a client that stops sending is dropped after ``body_timeout_s``.
  Both raise :class:`BodyRefused` (an HTTP 413 / 408 with a message), so nothing past the limit is read.
* :func:`read_multipart`: a streaming multipart reader for the upload routes. File parts are spooled to
  the data dir's temp area (``<data_dir>/tmp``, unnamed temp files that vanish when closed or when the
  process dies) and a part over the per-file cap stops being stored: it is kept only as a name so that
  the service can refuse it with a message while the other files go in.
"""

from __future__ import annotations

import tempfile
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path

import anyio
from python_multipart.multipart import MultipartParseError, MultipartParser, parse_options_header
from starlette.exceptions import HTTPException
from starlette.requests import Request

from app.config import Settings
from app.reporting.received import REPORT_BYTES

FORM_BYTES = 64 * 1024
"""Url-encoded forms (the login form, a logout with its CSRF field)."""
MASK_BYTES = 64 * 1024 * 1024
"""One label mask PNG."""
FIELD_BYTES = 64 * 1024
"""A non-file field of a multipart form (e.g. the upload's video options)."""
SPOOL_BYTES = 1024 * 1024
"""File parts stay in memory up to this size, then go to ``<data_dir>/tmp``."""
MAX_PARTS = 1000

UPLOAD_ROUTES = {("POST", "/api/flights/{flight_id}/media")}
MASK_ROUTES = {("POST", "/api/media/{media_id}/labels")}
REPORT_ROUTES = {("POST", "/api/reports/verify"), ("POST", "/api/reports/verify-pdf")}
"""A signed report (JSON, or its PDF) sent back for checking: its overlays make it larger than other JSON
(``REPORT_BYTES``, the largest report this server issues, ``app.reporting.received``)."""


class BodyRefused(HTTPException):
    """A body over its route's limit (413) or one that stopped arriving (408)."""


def body_limit(settings: Settings, method: str, template: str, content_type: str) -> int:
    """The largest body ``(method, template)`` accepts, in bytes."""
    if (method, template) in UPLOAD_ROUTES:
        return settings.max_request_bytes
    if (method, template) in MASK_ROUTES:
        return MASK_BYTES + FORM_BYTES
    if (method, template) in REPORT_ROUTES:
        return REPORT_BYTES
    if content_type.startswith("application/x-www-form-urlencoded"):
        return FORM_BYTES
    return settings.max_json_bytes


def too_large(limit: int) -> BodyRefused:
    size = f"{limit / 1e6:.0f} MB" if limit >= 1e6 else f"{limit / 1024:.0f} KB"
    return BodyRefused(413, f"request body larger than {size}")


class LimitedReceive:
    """``receive`` that counts body bytes and raises :class:`BodyRefused` past ``limit`` or after
    ``timeout_s`` without a message from the client."""

    def __init__(self, receive: Callable[[], Awaitable[dict]], limit: int, timeout_s: float):
        self._receive, self.limit, self.timeout_s, self.received = receive, limit, timeout_s, 0

    async def __call__(self) -> dict:
        with anyio.move_on_after(self.timeout_s) as scope:
            message = await self._receive()
        if scope.cancelled_caught:
            raise BodyRefused(408, f"request body not received within {self.timeout_s:g} s")
        if message["type"] == "http.request":
            self.received += len(message.get("body", b""))
            if self.received > self.limit:
                raise too_large(self.limit)
        return message


@dataclass
class FilePart:
    """One file of a multipart form; ``read()`` gives its bytes, or None when it was over the cap."""

    name: str
    filename: str
    file: tempfile.SpooledTemporaryFile | None
    size: int = 0
    over_cap: bool = False

    def read(self) -> bytes | None:
        if self.over_cap or self.file is None:
            return None
        self.file.seek(0)
        return self.file.read()

    def stream(self) -> tempfile.SpooledTemporaryFile | None:
        """The stored bytes as a file at its start (an orthomosaic is copied from it, never read whole), or None
        when it was over the cap."""
        if self.over_cap or self.file is None:
            return None
        self.file.seek(0)
        return self.file


@dataclass
class MultipartForm:
    """Fields (text, last value wins) and files of a multipart body, in order; ``close()`` frees the files."""

    fields: dict[str, str] = field(default_factory=dict)
    files: list[FilePart] = field(default_factory=list)

    def files_named(self, name: str) -> list[FilePart]:
        return [f for f in self.files if f.name == name]

    def close(self) -> None:
        for f in self.files:
            if f.file is not None:
                f.file.close()


class _Reader:
    """python-multipart callbacks that build a :class:`MultipartForm` within the caps."""

    def __init__(self, temp_dir: Path, max_file_bytes: int):
        self.form, self.temp_dir, self.max_file_bytes = MultipartForm(), temp_dir, max_file_bytes
        self.pending: list[tuple[FilePart, bytes]] = []
        self._header, self._value, self._headers = b"", b"", {}
        self._part: FilePart | None = None
        self._field: tuple[str, bytearray] | None = None

    def callbacks(self) -> dict:
        return {"on_part_begin": self.part_begin, "on_header_field": self.header_field,
                "on_header_value": self.header_value, "on_header_end": self.header_end,
                "on_headers_finished": self.headers_finished, "on_part_data": self.part_data,
                "on_part_end": self.part_end}

    def part_begin(self) -> None:
        self._headers, self._part, self._field = {}, None, None
        if len(self.form.files) + len(self.form.fields) >= MAX_PARTS:
            raise BodyRefused(413, f"more than {MAX_PARTS} parts in one form")

    def header_field(self, data: bytes, start: int, end: int) -> None:
        self._header += data[start:end]

    def header_value(self, data: bytes, start: int, end: int) -> None:
        self._value += data[start:end]

    def header_end(self) -> None:
        self._headers[self._header.lower()] = self._value
        self._header, self._value = b"", b""

    def headers_finished(self) -> None:
        _, options = parse_options_header(self._headers.get(b"content-disposition", b""))
        name = options.get(b"name")
        if name is None:
            raise BodyRefused(400, "a multipart part has no name (Content-Disposition)")
        name = name.decode("utf-8", "replace")
        if b"filename" in options:
            spool = tempfile.SpooledTemporaryFile(max_size=SPOOL_BYTES, dir=self.temp_dir)
            self._part = FilePart(name, options[b"filename"].decode("utf-8", "replace"), spool)
            self.form.files.append(self._part)
        else:
            self._field = (name, bytearray())

    def part_data(self, data: bytes, start: int, end: int) -> None:
        chunk = data[start:end]
        if self._field is not None:
            if len(self._field[1]) + len(chunk) > FIELD_BYTES:
                raise BodyRefused(413, f"form field {self._field[0]!r} larger than {FIELD_BYTES // 1024} KB")
            self._field[1].extend(chunk)
            return
        part = self._part
        if part is None or part.over_cap:
            return
        part.size += len(chunk)
        if part.size > self.max_file_bytes:  # stop storing it; what was spooled goes now
            part.over_cap = True
            part.file.close()
            part.file = None
            self.pending = [(p, c) for p, c in self.pending if p is not part]
            return
        self.pending.append((part, chunk))

    def part_end(self) -> None:
        if self._field is not None:
            self.form.fields[self._field[0]] = self._field[1].decode("utf-8", "replace")

    def flush(self) -> None:
        for part, chunk in self.pending:
            part.file.write(chunk)
        self.pending = []


async def read_multipart(request: Request, temp_dir: Path, max_file_bytes: int) -> MultipartForm:
    """The request's multipart body, streamed: files over ``max_file_bytes`` are marked, not stored.

    400 when the body is not multipart or is malformed; the route's :class:`LimitedReceive` bounds the whole."""
    ctype, params = parse_options_header(request.headers.get("content-type", ""))
    boundary = params.get(b"boundary")
    if ctype != b"multipart/form-data" or not boundary:
        raise BodyRefused(400, "send the files as multipart/form-data")
    temp_dir.mkdir(parents=True, exist_ok=True)
    reader = _Reader(temp_dir, max_file_bytes)
    parser = MultipartParser(boundary, reader.callbacks())
    try:
        async for chunk in request.stream():
            parser.write(chunk)
            if reader.pending:
                await anyio.to_thread.run_sync(reader.flush)
        parser.finalize()
    except MultipartParseError as exc:
        reader.form.close()
        raise BodyRefused(400, f"malformed multipart body: {exc}") from None
    except BaseException:
        reader.form.close()
        raise
    return reader.form
