"""What several routers share: cache headers, the ``size`` query, layer PNG responses with ETags, and the
upload form's video options."""

from __future__ import annotations

import hashlib
import json
from typing import Annotated

from fastapi import Query, Request, Response
from pydantic import ValidationError

from app.deps import StateDep
from app.maps import layers
from app.schemas import VideoOptions
from app.services.errors import Invalid

IMMUTABLE = "public, max-age=31536000, immutable"
"""Cache-Control of content-addressed responses (their URL or ETag changes with their content)."""
Size = Annotated[int | None, Query(ge=1, le=100_000, description="longest side wanted (px); omit for full size")]


def layer_png(request: Request, key: layers.LayerKey, state: StateDep, immutable: bool) -> Response:
    """The rendered layer of ``key``, or 304 when the client has it (the ETag is the key's hash)."""
    etag = '"' + hashlib.sha1(repr(key).encode()).hexdigest()[:24] + '"'
    headers = {"ETag": etag, "Cache-Control": IMMUTABLE if immutable else "no-cache"}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    return Response(layers.render_png(state.storage, key), media_type="image/png", headers=headers)


def parse_options(raw: str | None) -> VideoOptions | None:
    """The upload form's ``video`` field: JSON sampling options (422 naming the problem when invalid)."""
    if raw is None or not raw.strip():
        return None
    try:
        return VideoOptions.model_validate(json.loads(raw))
    except (ValueError, ValidationError) as exc:
        raise Invalid(f"video options: {exc}") from None


