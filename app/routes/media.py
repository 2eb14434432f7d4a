"""One media: JSON with its latest prediction, image pyramid levels, layer PNGs and readout data PNGs."""

from __future__ import annotations

import hashlib
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse

from app.deps import SessionDep, StateDep
from app.risk.decision import RuleName, rule_by_name
from app.schemas import MediaPublic
from app.services import layers, media, risk_tables

router = APIRouter(prefix="/api/media", tags=["media"])
Size = Annotated[int | None, Query(ge=1, le=100_000, description="longest side wanted (px); omit for full size")]
IMMUTABLE = "public, max-age=31536000, immutable"


@router.get("/{media_id}", response_model=MediaPublic)
def get_media(media_id: int, session: SessionDep, state: StateDep, table: int | None = None,
              rule: RuleName = "conservative") -> MediaPublic:
    """The media, its latest prediction (status, job, provenance) and risk shares under ``table``: ``risk`` from
    the class shares (argmax), ``risk_rule`` of the map under the decision ``rule`` (what the viewer draws)."""
    row = media.get(session, media_id)
    table_row = risk_tables.resolve(session, table)
    out = media.public(row, table_row, media.neighbours(session, row))
    return media.with_rule_shares(out, state.storage, row, table_row, rule_by_name(rule))


@router.get("/{media_id}/image", response_class=FileResponse)
def get_image(media_id: int, session: SessionDep, state: StateDep, size: Size = None) -> FileResponse:
    """The stored image level closest above ``size`` (a preview JPEG), or the original."""
    path, mime = layers.image_file(state.storage, media.get(session, media_id), size)
    return FileResponse(path, media_type=mime, headers={"Cache-Control": IMMUTABLE})


def _png(request: Request, key: layers.LayerKey, state: StateDep, immutable: bool) -> Response:
    etag = '"' + hashlib.sha1(repr(key).encode()).hexdigest()[:24] + '"'
    headers = {"ETag": etag, "Cache-Control": IMMUTABLE if immutable else "no-cache"}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    return Response(layers.render_png(state.storage, key), media_type="image/png", headers=headers)


@router.get("/{media_id}/layers/{layer}.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}, 409: {"description": "no finished prediction"}})
def get_layer(media_id: int, layer: layers.Layer, request: Request, session: SessionDep, state: StateDep,
              table: int | None = None, size: Size = None, rule: RuleName = "conservative") -> Response:
    """A layer of the latest prediction: class, risk, confidence or overlay; risk/overlay use ``table`` and the
    decision ``rule`` (conservative: the shipped rule, where the prediction stored its probabilities)."""
    row = media.get(session, media_id)
    levels = risk_tables.resolve(session, table).levels
    key = layers.layer_key(row, media.latest_prediction(row), levels, layer, size, rule_by_name(rule))
    return _png(request, key, state, immutable=table is not None or layer in ("class", "confidence"))


@router.get("/{media_id}/data/{kind}.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}, 409: {"description": "no finished prediction"}})
def get_data(media_id: int, kind: layers.DataKind, request: Request, session: SessionDep, state: StateDep,
             size: Size = None, table: int | None = None, rule: RuleName = "conservative") -> Response:
    """Grey PNG of raw values for the hover readout: class ids, confidence x 255, or risk levels (under
    ``table`` and ``rule``)."""
    row = media.get(session, media_id)
    levels = risk_tables.resolve(session, table).levels if kind == "risk" else []
    key = layers.layer_key(row, media.latest_prediction(row), levels, f"{kind}-data", size, rule_by_name(rule))
    return _png(request, key, state, immutable=kind != "risk" or table is not None)
