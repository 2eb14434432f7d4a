"""The one gate every request passes: route -> policy check, login, CSRF, inference rate, headers.

A pure ASGI middleware (it runs before FastAPI reads the body, so an anonymous caller learns nothing
from validation errors). For each request it finds the matched route's path template, then:

1. public (``app.policy.PUBLIC``)? go on. Otherwise identify the caller: ``Authorization: Bearer TOKEN``
   (API token) or the session cookie. None -> 401 (HTML GETs are redirected to /login).
2. the (method, template) must be in ``app.policy.POLICY`` (else 403 naming the missing entry) and
   list the caller's role (else 403).
3. cookie sessions on POST/PUT/PATCH/DELETE must echo the session's CSRF token in ``X-CSRF-Token``
   (or, for url-encoded forms, a ``csrf_token`` field). Bearer calls are exempt (no ambient credential).
4. the body is read within its route class's limit (``app.request_body``: 413 while reading, 408 when it
   stops arriving), chunked or not.
5. routes in ``app.policy.RATE_LIMITED`` draw from the caller's token bucket (429 with a message).
6. every response gets the security headers (CSP without inline scripts, nosniff, frame-ancestors).

The caller lands in ``request.state``: ``user_id``, ``username``, ``role``, ``csrf_token``, ``session_id``,
``token_id``.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import re
import time
from dataclasses import dataclass
from urllib.parse import parse_qs, quote

import anyio
from fastapi.routing import iter_route_contexts
from starlette.routing import Match

from app import policy, request_body
from app.error_pages import render_error_page, wants_html
from app.services import accounts

SESSION_COOKIE = "groundrisk_session"
CSRF_HEADER = "x-csrf-token"
UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
       "connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
DOCS_PATHS = ("/docs",)
HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"same-origin"),
    (b"cross-origin-opener-policy", b"same-origin"),
]


@dataclass
class Caller:
    user_id: int
    username: str
    role: str
    csrf_token: str | None  # None for bearer-token calls (CSRF exempt)
    session_id: int | None = None  # the browser session (None for bearer-token calls)
    token_id: int | None = None  # the API token (None for browser sessions)


def warm_routes(app) -> None:
    """Build FastAPI's per-route contexts once, while the app is made: the first request would otherwise
    build them (and their parameter models) lazily in a server thread."""
    for _ in iter_route_contexts(app.router.routes):
        pass


def match_route(app, scope) -> tuple[str | None, bool]:
    """(path template of the route matching ``scope``, whether the match was full)."""
    partial = None
    for route in iter_route_contexts(app.router.routes):  # flattens included routers (FastAPI >= 0.16x)
        match, _ = route.matches(scope)
        if match == Match.FULL:
            return route.path, True
        if match == Match.PARTIAL and partial is None:
            partial = route.path
    return partial, False


class TokenBucket:
    """Per-key buckets of ``burst`` tokens refilled at ``rate_per_minute``."""

    def __init__(self) -> None:
        self._state: dict[object, tuple[float, float]] = {}

    def take(self, key: object, rate_per_minute: float, burst: int) -> float:
        """Take one token; returns 0 when allowed, else the seconds until one is available."""
        now = time.monotonic()
        tokens, last = self._state.get(key, (float(burst), now))
        tokens = min(float(burst), tokens + (now - last) * rate_per_minute / 60.0)
        if tokens >= 1.0:
            self._state[key] = (tokens - 1.0, now)
            return 0.0
        self._state[key] = (tokens, now)
        return (1.0 - tokens) * 60.0 / rate_per_minute


def _header(scope, name: bytes) -> str | None:
    for k, v in scope.get("headers", ()):
        if k == name:
            return v.decode("latin-1")
    return None


def _cookie(scope, name: str) -> str | None:
    raw = _header(scope, b"cookie") or ""
    for part in raw.split(";"):
        k, _, v = part.strip().partition("=")
        if k == name:
            return v
    return None


def _identify(state, scope) -> Caller | None:
    """The caller from a bearer token or the session cookie (runs in a worker thread: DB access)."""
    auth = _header(scope, b"authorization") or ""
    with state.session_factory() as session:
        if auth[:7].lower() == "bearer ":
            token = accounts.active_token(session, auth[7:].strip())
            return Caller(token.user.id, token.user.username, token.user.role, None, token_id=token.id) if token \
                else None
        secret = _cookie(scope, SESSION_COOKIE)
        row = accounts.find_session(session, secret) if secret else None
        return Caller(row.user.id, row.user.username, row.user.role, row.csrf_token, row.id) if row else None


async def _audit_denial(state, scope, caller: Caller | None, template: str, status: int, reason: str) -> None:
    """One refused request into the aggregated audit (``app.services.denials``)."""
    client = scope.get("client")
    await anyio.to_thread.run_sync(lambda: state.denials.note(
        action="request.denied", address=client[0] if client else "unknown",
        actor=caller.username if caller else None, subject=f"{scope['method']} {template}", status=status,
        detail={"reason": reason}))


def _wants_html(scope) -> bool:
    return wants_html(scope["path"], _header(scope, b"accept") or "")


async def _read_body(receive) -> bytes:
    """The whole request body (``receive`` is a :class:`request_body.LimitedReceive`: it bounds the size)."""
    body, more = b"", True
    while more:
        message = await receive()
        if message["type"] != "http.request":
            return body
        body += message.get("body", b"")
        more = message.get("more_body", False)
    return body


def _csp(scope) -> str:
    """The pages' CSP; with a basemap (GROUNDRISK_BASEMAP_URL) its origin may also serve images (map tiles)."""
    state = getattr(scope["app"].state, "groundrisk", None)
    origin = state.settings.basemap_origin if state is not None else None
    return CSP.replace("img-src 'self'", f"img-src 'self' {origin}", 1) if origin else CSP


def _docs_csp(body: bytes) -> str:
    """CSP for the Swagger UI page (its files are local): the hash of each inline script it carries."""
    hashes = " ".join("'sha256-" + base64.b64encode(hashlib.sha256(s).digest()).decode() + "'"
                      for s in re.findall(rb"<script>(.*?)</script>", body, re.S))
    return (f"default-src 'self'; script-src 'self' {hashes}; style-src 'self' 'unsafe-inline'; "
            f"img-src 'self' data:; worker-src blob:; frame-ancestors 'none'")


class SecurityMiddleware:
    def __init__(self, app):
        self.app = app
        self.buckets = TokenBucket()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        send = self._with_headers(scope, send)
        api = scope["app"]
        state = getattr(api.state, "groundrisk", None)
        method = scope["method"]
        template, full = match_route(api, scope)
        if not full:
            return await self.app(scope, receive, send)  # 404 / 405 from the router
        if state is None:  # before the lifespan ran: nothing to check against, so refuse
            return await self._deny(scope, send, 503, "server starting")
        limit = request_body.body_limit(state.settings, method, template, _header(scope, b"content-type") or "")
        length = _header(scope, b"content-length")
        if length and length.isdigit() and int(length) > limit:
            refusal = request_body.too_large(limit)
            return await self._deny(scope, send, refusal.status_code, refusal.detail)
        receive = request_body.LimitedReceive(receive, limit, state.settings.body_timeout_s)
        caller = await anyio.to_thread.run_sync(_identify, state, scope)
        if caller is not None:
            scope.setdefault("state", {}).update(user_id=caller.user_id, username=caller.username,
                                                  role=caller.role, csrf_token=caller.csrf_token,
                                                  session_id=caller.session_id, token_id=caller.token_id)
        if policy.is_public(method, template):
            return await self.app(scope, receive, send)
        if caller is None:
            if method == "GET" and _wants_html(scope):
                return await self._redirect(send, "/login?next=" + quote(scope["path"], safe="/"))
            await _audit_denial(state, scope, None, template, 401, "no valid credential")
            return await self._deny(scope, send, 401, "login required (session cookie or Authorization: Bearer)")
        roles = policy.allowed_roles(method, template)
        if roles is None:
            await _audit_denial(state, scope, caller, template, 403, "no policy entry")
            return await self._deny(scope, send, 403, f"no policy entry for ({method!r}, {template!r}): "
                                                      "add it to app.policy.POLICY")
        if caller.role not in roles:
            await _audit_denial(state, scope, caller, template, 403, f"role {caller.role}")
            return await self._deny(scope, send, 403, f"role {caller.role} may not {method} {template} "
                                                      f"(allowed: {', '.join(roles)})")
        if method in UNSAFE and caller.csrf_token is not None:
            try:
                receive, ok = await self._check_csrf(scope, receive, caller.csrf_token)
            except request_body.BodyRefused as exc:
                return await self._deny(scope, send, exc.status_code, exc.detail)
            if not ok:
                await _audit_denial(state, scope, caller, template, 403, "CSRF token")
                return await self._deny(scope, send, 403, "CSRF token missing or wrong (send X-CSRF-Token)")
        if (method, template) in policy.RATE_LIMITED:
            wait = self.buckets.take(caller.user_id, state.settings.inference_rate_per_minute,
                                     state.settings.inference_burst)
            if wait:
                return await self._deny(scope, send, 429, f"too many inference requests: try again in "
                                                          f"{wait:.0f} s", {b"retry-after": str(int(wait) + 1)})
        return await self.app(scope, receive, send)

    async def _check_csrf(self, scope, receive, expected: str):
        """(receive to pass on, whether the token matched); form bodies are read and replayed."""
        given = _header(scope, CSRF_HEADER.encode())
        if given is not None:
            return receive, hmac.compare_digest(given, expected)
        ctype = _header(scope, b"content-type") or ""
        if not ctype.startswith("application/x-www-form-urlencoded"):
            return receive, False
        body = await _read_body(receive)
        field = parse_qs(body.decode("latin-1")).get("csrf_token", [""])[0]
        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        return replay, hmac.compare_digest(field, expected)

    def _with_headers(self, scope, send):
        docs = scope["path"] in DOCS_PATHS

        async def wrapped(message):
            if message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", []) if k != b"content-security-policy"]
                headers += HEADERS
                if not docs:
                    headers.append((b"content-security-policy", _csp(scope).encode()))
                message = {**message, "headers": headers}
                if docs:
                    wrapped.start = message
                    return None
            elif docs and message["type"] == "http.response.body" and wrapped.start is not None:
                start, wrapped.start = wrapped.start, None
                start["headers"].append((b"content-security-policy", _docs_csp(message.get("body", b"")).encode()))
                await send(start)
            return await send(message)

        wrapped.start = None
        return wrapped

    async def _deny(self, scope, send, status: int, detail: str, extra: dict | None = None):
        if _wants_html(scope):
            body, ctype = render_error_page(scope, status, detail), b"text/html; charset=utf-8"
        else:
            body, ctype = json.dumps({"detail": detail}).encode(), b"application/json"
        headers = [(b"content-type", ctype), (b"content-length", str(len(body)).encode())]
        if status == 401:
            headers.append((b"www-authenticate", b"Bearer"))
        headers += [(k, v.encode()) for k, v in (extra or {}).items()]
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

    async def _redirect(self, send, location: str):
        await send({"type": "http.response.start", "status": 303,
                    "headers": [(b"location", location.encode()), (b"content-length", b"0")]})
        await send({"type": "http.response.body", "body": b""})
