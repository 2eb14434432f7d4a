"""One media (an upload or a sampled video frame): JSON with its latest prediction, image pyramid levels, layer
PNGs (a frame's also ``remembered``) and readout data PNGs; (re)processing with the active model."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request, Response, status
from fastapi.responses import FileResponse

from app.deps import CurrentUser, SessionDep, StateDep
from app.maps import layers, previews
from app.risk.buffers import BufferName, buffers_by_name
from app.risk.decision import RuleName, rule_by_name
from app.routes.common import IMMUTABLE, Size, layer_png
from app.schemas import JobPublic, MediaPublic, VideoOptions
from app.services import deletion, job_kinds, labels, media, orthomosaics, processing, risk_tables
from app.services.errors import Invalid
from app.services.video import outputs as video_outputs
from app.services.video import runs as video_runs
from app.vocabulary import DataKind, Layer, MediaKind

router = APIRouter(prefix="/api/media", tags=["media"])
Source = Literal["record", "prediction"]
"""Which map a layer shows: the map of record (the newest accepted label, else the prediction) or the prediction."""


def record_label(session, media_id: int, source: Source):
    return labels.record_label(session, media_id) if source == "record" else None


@router.get("/{media_id}", response_model=MediaPublic)
def get_media(media_id: int, session: SessionDep, state: StateDep, table: int | None = None,
              rule: RuleName = "conservative", buffers: BufferName = "default",
              order: media.WalkOrder = "uploaded", source: Source = "record") -> MediaPublic:
    """The media, its latest prediction (status, job, provenance) and risk shares under ``table``: ``risk`` from
    the class shares (argmax), ``risk_rule`` of the map under the decision ``rule`` and safety ``buffers``
    (what the viewer draws; ``risk_rule.buffers`` says which). ``prev_id``/``next_id`` walk the flight in
    ``order``: upload order, or a review walk highest first by ``review``'s priority (``uncertainty``) or its
    doubt about people and vehicles (``high_doubt``), or the walk for retraining (``balanced``: in turn the most
    doubt about people and the most doubt of classes not yet covered); ``review`` also holds the regions that
    drive it and its doubt per class.
    ``source``: the map of record (an accepted label when there is one, ``risk_rule.record`` says which) or the
    model's prediction. A video frame's ``frame`` says which frame it is (video, index, time, the newest run that
    sampled it). ``history``: every prediction of it, oldest first, with its model and the label versions that
    corrected it."""
    row = media.get(session, media_id)
    risk_table = risk_tables.resolve(session, table)
    out = media.public(row, risk_table, media.neighbours(session, row, order, state.storage, risk_table))
    out.frame = video_runs.frame_facts(session, row)
    out.review = media.review(state.storage, row, risk_table)
    out.history = media.history(session, row)
    return media.with_rule_shares(out, state.storage, row, risk_table, rule_by_name(rule), buffers_by_name(buffers),
                                  record_label(session, media_id, source))


@router.post("/{media_id}/process", response_model=JobPublic, status_code=status.HTTP_202_ACCEPTED,
             responses={409: {"description": "a prediction or analysis of it is queued or running"},
                        422: {"description": "a sampled video frame, or sampling options for an image"}})
def process(media_id: int, session: SessionDep, state: StateDep, user: CurrentUser,
            options: VideoOptions | None = None) -> JobPublic:
    """Queue a new prediction of an image by the active model, beside its earlier ones (no body; its labels stay,
    each names the prediction it corrected), or a new analysis of a video: ``rate_fps`` (null: every frame),
    ``start_s``/``end_s``, memory ``window`` (past frames, 0: none) and ``decay`` (levels lost per frame),
    ``table``. A sampled frame is re-processed with its video (422)."""
    job = processing.process(session, state.storage, media.get(session, media_id), options, actor=user.username)
    return job_kinds.public(session, job)


@router.delete("/{media_id}")
def delete_media(media_id: int, session: SessionDep, user: CurrentUser) -> dict:
    """Delete a media with its predictions, labels and (a video) its runs and sampled frames (audited; 409
    while its job runs)."""
    return deletion.delete_media(session, media.get(session, media_id), actor=user.username)


@router.get("/{media_id}/image", response_class=FileResponse)
def get_image(media_id: int, session: SessionDep, state: StateDep, size: Size = None) -> FileResponse:
    """The stored image level closest above ``size`` (a preview JPEG), or the original."""
    path, mime = previews.image_file(state.storage, media.get(session, media_id), size)
    return FileResponse(path, media_type=mime, headers={"Cache-Control": IMMUTABLE})


@router.get("/{media_id}/layers/{layer}.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}},
                       409: {"description": "no finished prediction; remembered: not a frame, or no memory; an "
                                             "orthomosaic's class or confidence layer, or one without size"}})
def get_layer(media_id: int, layer: Layer, request: Request, session: SessionDep, state: StateDep,
              table: int | None = None, size: Size = None, rule: RuleName = "conservative",
              buffers: BufferName = "default", source: Source = "record") -> Response:
    """A layer of the map of record (``source=prediction``: of the latest prediction): class, risk, confidence
    or overlay; risk/overlay use ``table``, the
    decision ``rule`` (conservative: the shipped rule, where the prediction stored its probabilities) and the
    safety ``buffers`` (default: people 2 m, very high 1 m where the ground scale is known, else pixels).
    ``remembered`` (a video frame): the temporal memory of the newest run that sampled it, decided by that run's
    rule and table (``table``, ``rule``, ``buffers`` and ``source`` do not apply). An orthomosaic's ``risk`` and
    ``overlay`` at ``size`` up to 1024: its latest run's risk COG (default table, shipped rule, default buffers)
    read from its overviews, the worst level of each block, transparent outside the mosaic (``table`` refused;
    ``rule``, ``buffers`` and ``source`` do not apply); its other layers are its tiles."""
    row = media.get(session, media_id)
    if layer == Layer.REMEMBERED:
        png = video_outputs.remembered_layer(session, state.storage, row, size)
        return Response(png, media_type="image/png", headers={"Cache-Control": "no-cache"})
    if row.kind == MediaKind.ORTHO:
        if table is not None:
            raise Invalid("table: an orthomosaic's layers are its run's, under the default risk table")
        png, version = orthomosaics.overview_png(state.storage, row, layer, size)
        headers = {"ETag": f'"{version}"', "Cache-Control": "no-cache"}
        if request.headers.get("if-none-match") == headers["ETag"]:
            return Response(status_code=304, headers=headers)
        return Response(png, media_type="image/png", headers=headers)
    risk_table = risk_tables.resolve(session, table)
    key = layers.layer_key(row, media.latest_prediction(row), risk_table, layer, size, rule_by_name(rule),
                           buffers_by_name(buffers), record_label(session, media_id, source))
    return layer_png(request, key, state, immutable=table is not None or layer in ("class", "confidence"))


@router.get("/{media_id}/data/{kind}.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}, 409: {"description": "no finished prediction"}})
def get_data(media_id: int, kind: DataKind, request: Request, session: SessionDep, state: StateDep,
             size: Size = None, table: int | None = None, rule: RuleName = "conservative",
             buffers: BufferName = "default", source: Source = "record") -> Response:
    """Grey PNG of raw values for the hover readout: class ids, confidence x 255, or risk levels (under
    ``table``, ``rule`` and ``buffers``), of the map of record or (``source=prediction``) the prediction."""
    row = media.get(session, media_id)
    risk_table = risk_tables.resolve(session, table) if kind == "risk" else None
    key = layers.layer_key(row, media.latest_prediction(row), risk_table, f"{kind}-data", size, rule_by_name(rule),
                           buffers_by_name(buffers), record_label(session, media_id, source))
    return layer_png(request, key, state, immutable=kind != "risk" or table is not None)
