"""Label versions (save over a parent, list, PNG, submit, review), superpixels for the wand, dataset export."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Query, Response, UploadFile

from app.deps import CurrentUser, SessionDep, StateDep
from app.schemas import LabelPublic, ReviewCreate
from app.services import exports, labels, media, superpixels
from app.services.errors import Invalid

router = APIRouter(tags=["labels"])
IMMUTABLE = "public, max-age=31536000, immutable"
MAX_MASK_BYTES = 64 * 1024 * 1024


@router.post("/api/media/{media_id}/labels", response_model=LabelPublic, status_code=201,
             responses={409: {"description": "the parent is not the newest version; `latest` is"}})
async def save_label(media_id: int, session: SessionDep, state: StateDep, user: CurrentUser,
                     mask: Annotated[UploadFile, File(description="PNG of SDD class ids, 255 = unlabelled")],
                     parent: Annotated[str, Form(description="'prediction:ID' (first version) or 'label:ID'")]):
    """Save a corrected mask as a new version over ``parent``; 409 with ``latest`` if someone saved first."""
    data = await mask.read(MAX_MASK_BYTES + 1)
    if len(data) > MAX_MASK_BYTES:
        raise Invalid("mask: file too large")
    row = labels.save(session, state.storage, media.get(session, media_id), mask_png=data, parent=parent,
                      author=user.username)
    return labels.public(row)


@router.get("/api/media/{media_id}/labels", response_model=list[LabelPublic])
def list_labels(media_id: int, session: SessionDep) -> list[LabelPublic]:
    """Every saved version of the media's labels, oldest first (the last is the one to edit)."""
    media.get(session, media_id)
    return [labels.public(r) for r in labels.for_media(session, media_id)]


@router.get("/api/labels/{label_id}.png", response_class=Response, responses={200: {"content": {"image/png": {}}}})
def label_png(label_id: int, session: SessionDep, state: StateDep) -> Response:
    """The label's indexed PNG (grey, SDD ids, 255 = unlabelled)."""
    row = labels.get(session, label_id)
    return Response(state.storage.read("mask", row.mask_sha256), media_type="image/png",
                    headers={"Cache-Control": IMMUTABLE, "ETag": f'"{row.mask_sha256[:24]}"'})


@router.post("/api/labels/{label_id}/submit", response_model=LabelPublic)
def submit_label(label_id: int, session: SessionDep, user: CurrentUser) -> LabelPublic:
    return labels.public(labels.submit(session, labels.get(session, label_id), actor=user.username))


@router.post("/api/labels/{label_id}/review", response_model=LabelPublic)
def review_label(label_id: int, body: ReviewCreate, session: SessionDep, user: CurrentUser) -> LabelPublic:
    """Accept or reject a submitted label (with a comment; required to reject)."""
    row = labels.review(session, labels.get(session, label_id), decision=body.decision, comment=body.comment,
                        actor=user.username)
    return labels.public(row)


@router.get("/api/media/{media_id}/superpixels.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}})
def superpixels_png(media_id: int, session: SessionDep, state: StateDep) -> Response:
    """SLIC superpixels at a working size (<= 1024 px): RGB PNG, id = R + 256 G (computed once, cached)."""
    data = superpixels.png(state.storage, media.get(session, media_id))
    return Response(data, media_type="image/png", headers={"Cache-Control": IMMUTABLE})


@router.get("/api/exports/labels.zip", response_class=Response, responses={200: {"content": {"application/zip": {}}}})
def export_labels(session: SessionDep, state: StateDep,
                  flight: Annotated[int | None, Query(description="one flight (default: all)")] = None) -> Response:
    """Accepted labels as a deterministic zip: images/, labels/, class_dict.csv, manifest.json, coco.json."""
    data, _ = exports.build_zip(session, state.storage, flight)
    name = f"labels-flight{flight}.zip" if flight is not None else "labels.zip"
    return Response(data, media_type="application/zip",
                    headers={"Content-Disposition": f'attachment; filename="{name}"'})
