"""Errors as the caller wants them: an HTML page for a browser asking for a page, else JSON ``{"detail": ...}``
(always under /api). Used by the app's exception handlers (``app.main``) and by ``app.security``'s
refusals, which are made before FastAPI runs."""

from __future__ import annotations

from fastapi import Request
from fastapi.responses import HTMLResponse, JSONResponse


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
