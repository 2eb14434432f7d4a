"""A report sent back for checking (``POST /api/reports/verify`` with its JSON, ``/verify-pdf`` with its PDF), read
within bounds before anything is parsed: a small PDF whose embedded ``report.json`` inflates a thousandfold, or
a JSON of millions of tiny members, would otherwise cost gigabytes per request.

* :func:`report_from_json`: at most :data:`REPORT_BYTES` and :data:`MAX_REPORT_ITEMS` members (counted on the
  bytes, before parsing; :class:`TooLarge`, HTTP 413), a JSON object without duplicate keys (a reader keeping the
  first and one keeping the last would check different reports; :class:`NotAReport`, 422).
* :func:`report_from_pdf`: the embedded ``report.json`` (:data:`EMBEDDED_NAME`) inflated while it is read and
  stopped past :data:`REPORT_BYTES`; only the filters this server writes (none or FlateDecode, no predictor);
  pypdf's own errors and limits, an encrypted file, a name tree that is not one: 422 or 413, never a 500.

:data:`REPORT_BYTES` is the largest report this server issues (its overlays are at most ``OVERLAY_SIDE`` px
JPEGs, one per image, and a video's key frames a few ``KEY_FRAME_SIDE`` px JPEGs: app.services.report_images)
with a margin; it is also the body limit of both routes (``app.request_body``).
"""

from __future__ import annotations

import io
import json
import zlib

from app.services.errors import ServiceError

REPORT_BYTES = 64 * 1024 * 1024
"""The largest report JSON (sent, or embedded in a PDF, once inflated) that is checked."""
MAX_REPORT_ITEMS = 1_000_000
"""The most JSON members (objects, arrays, and the values they hold, counted by ``{``, ``[`` and ``,``) a report
may have; a real one has a few hundred per image."""
EMBEDDED_NAME = "report.json"
"""The name of the signed report JSON a report PDF carries as an embedded file."""


class NotAReport(ServiceError):
    status_code = 422


class TooLarge(ServiceError):
    status_code = 413


def _no_duplicates(pairs: list[tuple[str, object]]) -> dict:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set[str] = set()
        twice = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise NotAReport(f"the report names {twice!r} twice in one object: not a report this server wrote")
    return out


def report_from_json(data: bytes, what: str = "the report") -> dict:
    """The report object in ``data`` (JSON bytes), checked for size and shape before and while it is parsed."""
    if len(data) > REPORT_BYTES:
        raise TooLarge(f"{what} is larger than {REPORT_BYTES // (1024 * 1024)} MiB: larger than any report this "
                       "server issues")
    items = data.count(b"{") + data.count(b"[") + data.count(b",")
    if items > MAX_REPORT_ITEMS:
        raise TooLarge(f"{what} has over {MAX_REPORT_ITEMS} JSON members: more than any report this server issues")
    try:
        report = json.loads(data, object_pairs_hook=_no_duplicates)
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise NotAReport(f"{what} is not JSON") from None
    if not isinstance(report, dict):
        raise NotAReport(f"{what} is not a report (a JSON object)")
    return report


def _inflate(stream) -> bytes:
    """The decoded bytes of an embedded file's stream, at most :data:`REPORT_BYTES` (inflated as it is read)."""
    filters = stream.get("/Filter")
    filters = [] if filters is None else list(filters) if isinstance(filters, list) else [filters]
    if filters not in ([], ["/FlateDecode"]) or stream.get("/DecodeParms") is not None:
        raise NotAReport(f"the PDF's {EMBEDDED_NAME} is encoded as {filters}: not as this server writes it")
    raw = stream._data  # the stream's bytes as stored (pypdf's get_data() would inflate all of it at once)
    if not filters:
        data = raw
    else:
        inflater = zlib.decompressobj()
        try:
            data = inflater.decompress(raw, REPORT_BYTES + 1)
        except zlib.error:
            raise NotAReport(f"the PDF's {EMBEDDED_NAME} does not inflate") from None
    if len(data) > REPORT_BYTES:
        raise TooLarge(f"the PDF's {EMBEDDED_NAME} inflates to more than {REPORT_BYTES // (1024 * 1024)} MiB: "
                       "larger than any report this server issues")
    return data


def _embedded_stream(reader):
    """The stream of the embedded file named :data:`EMBEDDED_NAME`, or None."""
    for entry in reader.attachment_list:
        if entry.name != EMBEDDED_NAME:
            continue
        ef = entry.pdf_object.get("/EF")
        ef = ef.get_object() if ef is not None else None
        stream = ef.get("/F") if hasattr(ef, "get") else None
        stream = stream.get_object() if stream is not None else None
        if stream is None or not hasattr(stream, "_data"):
            raise NotAReport(f"the PDF's {EMBEDDED_NAME} entry holds no file")
        return stream
    return None


def report_from_pdf(pdf: bytes) -> dict:
    """The signed report JSON a report PDF carries (``app.reporting.render_pdf``), read within bounds."""
    from pypdf import PdfReader
    from pypdf.errors import LimitReachedError, PyPdfError

    try:
        reader = PdfReader(io.BytesIO(pdf))
        if reader.is_encrypted:
            raise NotAReport("the PDF is encrypted: this server's reports are not")
        stream = _embedded_stream(reader)
        data = _inflate(stream) if stream is not None else None
    except LimitReachedError as exc:
        raise TooLarge(f"the PDF is beyond the reader's limits: {exc}") from None
    except (PyPdfError, ValueError, KeyError, TypeError, AttributeError, IndexError, NotImplementedError,
            RecursionError, zlib.error) as exc:
        raise NotAReport(f"not a readable PDF: {type(exc).__name__}: {exc}"[:300]) from None
    if data is None:
        raise NotAReport(f"the PDF carries no embedded {EMBEDDED_NAME}: not a groundrisk report, or one made "
                         "before reports embedded their signed JSON")
    return report_from_json(data, f"the PDF's {EMBEDDED_NAME}")
