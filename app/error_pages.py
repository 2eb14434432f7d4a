"""Errors as the caller wants them: an HTML page for a browser asking for a page, else JSON ``{"detail": ...}``
(always under /api). Used by the app's exception handlers (:func:`install_handlers`, called by ``app.main``:
a service's refusal, an invalid request, a value the database cannot hold, an unexpected error) and by
``app.security``'s refusals, which are made before FastAPI runs."""

from __future__ import annotations

import errno
import logging

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from sqlalchemy.exc import DataError

from app.services.errors import ServiceError

log = logging.getLogger(__name__)


def disk_full(exc: BaseException | None) -> bool:
    """Whether ``exc`` (or what caused it) is a full disk: ENOSPC/EDQUOT from a file write, or SQLite's
    "database or disk is full" (SQLITE_FULL)."""
    seen = 0
    while exc is not None and seen < 10:
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if "database or disk is full" in str(getattr(exc, "orig", None) or exc):
            return True
        exc, seen = exc.__cause__ or exc.__context__, seen + 1
    return False


def wants_html(path: str, accept: str) -> bool:
    return not path.startswith("/api") and "text/html" in accept


def error_response(request: Request, status: int, detail: str, **extra) -> JSONResponse | HTMLResponse:
    if wants_html(request.url.path, request.headers.get("accept", "")):
        return request.app.state.templates.TemplateResponse(
            request, "error.html", {"status": status, "detail": detail}, status_code=status)
    return JSONResponse({"detail": detail, **extra}, status_code=status)


def render_error_page(scope, status: int, detail: str) -> bytes:
    """The HTML error page for a refusal made outside FastAPI (``app.security``)."""
    request = Request(scope)
    return request.app.state.templates.TemplateResponse(
        request, "error.html", {"status": status, "detail": detail}, status_code=status).body


def _validation_message(errors: list[dict]) -> str:
    parts = []
    for e in errors:
        loc = ".".join(str(p) for p in e.get("loc", ()) if p not in ("body", "query", "path"))
        parts.append(f"{loc}: {e.get('msg')}" if loc else str(e.get("msg")))
    return "; ".join(parts) or "invalid request"


def install_handlers(api: FastAPI) -> None:
    """The app's exception handlers: every error answered by :func:`error_response`."""

    @api.exception_handler(ServiceError)
    async def service_error(request: Request, exc: ServiceError):
        response = error_response(request, exc.status_code, exc.detail, **jsonable_encoder(exc.extra))
        if isinstance(exc.extra.get("retry_after"), int):  # a refusal that says when to come back (429, 503)
            response.headers["Retry-After"] = str(exc.extra["retry_after"])
        return response

    @api.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError):
        errors = jsonable_encoder(exc.errors(), custom_encoder={bytes: lambda b: b[:80].decode("latin-1")})
        for e in errors:
            e.pop("input", None)  # never echo (possibly huge or binary) input back
        return error_response(request, 422, _validation_message(errors), errors=errors)

    @api.exception_handler(OverflowError)  # e.g. an id beyond SQLite's 64-bit INTEGER
    @api.exception_handler(DataError)  # PostgreSQL: an id beyond its 32-bit INTEGER, a NUL character in text
    async def out_of_range(request: Request, exc: Exception):
        return error_response(request, 422, "a value in the request does not fit the database (a number out of range "
                                    "or a NUL character)")

    @api.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception):
        if disk_full(exc):  # a clear 507 that says so, not a generic 500 (nothing was saved: writes are atomic)
            log.error("disk full on %s: %s", request.url.path, exc)
            return error_response(request, 507, "the server's disk is full: nothing was saved; tell its operator")
        log.exception("unhandled error on %s", request.url.path)
        return error_response(request, 500, "internal server error")
