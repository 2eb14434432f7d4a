"""Label versions (save over a parent, list, PNG, submit, review), superpixels for the wand, the editor's
model-assisted GrabCut, dataset export."""

from __future__ import annotations

import tempfile
from functools import partial
from typing import Annotated

from fastapi import APIRouter, Query, Response
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.background import BackgroundTask

from app.deps import CurrentUser, MaskForm, SessionDep, StateDep, multipart_body
from app.maps import superpixels
from app.request_body import MASK_BYTES
from app.routes.common import IMMUTABLE
from app.schemas import GrabCutRequest, LabelPublic, ReviewCreate, ReviewInboxItem
from app.services import assist, exports, labels, media, work_inbox
from app.services.errors import Invalid

router = APIRouter(tags=["labels"])


@router.post("/api/media/{media_id}/labels", response_model=LabelPublic, status_code=201,
             responses={409: {"description": "the parent is not the newest version; `latest` is"}},
             openapi_extra=multipart_body({
                 "mask": {"type": "string", "format": "binary",
                          "description": "PNG of SDD class ids, 255 = unlabelled"},
                 "parent": {"type": "string", "description": "'prediction:ID' (first version) or 'label:ID'"}},
                 ["mask", "parent"]))
def save_label(media_id: int, session: SessionDep, state: StateDep, user: CurrentUser, form: MaskForm):
    """Save a corrected mask as a new version over ``parent``; 409 with ``latest`` if someone saved first."""
    masks, parent = form.files_named("mask"), form.fields.get("parent")
    if not masks or parent is None:
        raise Invalid("send the fields 'mask' (a PNG file) and 'parent'")
    data = masks[0].read()
    if data is None:
        raise Invalid(f"mask: file larger than {MASK_BYTES // 2**20} MiB")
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


@router.get("/api/labels/{label_id}/diff.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}, "description": "RGBA, transparent where the label agrees "
                             "with its prediction; elsewhere R = predicted class, G = label class, B = A = 255. "
                             "X-Changed-Pixels: how many differ"}})
def label_diff_png(label_id: int, session: SessionDep, state: StateDep) -> Response:
    """The reviewer's compare layer: where the label differs from the prediction it corrects, and from what to
    what (the viewer's Compare mode draws it over the image and reads it under the pointer)."""
    png, changed = labels.diff_png(state.storage, labels.get(session, label_id))
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-cache",
                                                          "X-Changed-Pixels": str(changed)})


@router.get("/api/review-inbox", response_model=list[ReviewInboxItem])
def review_inbox(session: SessionDep) -> list[dict]:
    """Submitted labels awaiting review across flights (video frames included), newest first."""
    return labels.review_inbox(session)


@router.get("/api/inbox")
def inbox(session: SessionDep, state: StateDep, user: CurrentUser) -> dict:
    """What awaits the caller (issue 38): ``rejected`` (their newest label was rejected: reviewer, comment),
    ``drafts`` (unsubmitted, ``propagated_from`` where carried to a video frame), ``submitted`` (awaiting a
    reviewer), ``assigned`` (images and frames assigned to them, not yet submitted) and ``queue`` (unlabelled,
    unassigned images, most uncertain first); each row's ``url`` opens it."""
    return work_inbox.inbox(session, state.storage, user.username)


class Assignee(BaseModel):
    """Body of PUT /api/media/{id}/assignee (one field, kept beside its route)."""

    model_config = ConfigDict(extra="forbid")
    username: str | None = Field(max_length=64, description="the labeller, or null: nobody")


@router.put("/api/media/{media_id}/assignee", responses={422: {"description": "a video, or not a labeller"}})
def assign(media_id: int, body: Assignee, session: SessionDep, user: CurrentUser) -> dict:
    """Assign an image or video frame to a labeller (it is in their inbox until a label of it is submitted or
    accepted), or to nobody; audited."""
    row = work_inbox.assign(session, media.get(session, media_id), body.username, actor=user.username)
    return {"media_id": row.id, "assignee": row.assignee}


class SubmitMany(BaseModel):
    """Body of POST /api/labels/submit (one field, kept beside its route)."""

    model_config = ConfigDict(extra="forbid")
    label_ids: list[int] = Field(min_length=1, max_length=500, description="drafts to submit, all or none")


@router.post("/api/labels/submit", response_model=list[LabelPublic],
             responses={409: {"description": "one is not a draft, not the caller's or not its media's newest"}})
def submit_labels(body: SubmitMany, session: SessionDep, user: CurrentUser) -> list[LabelPublic]:
    """Submit several of one's drafts for review in one transaction (all or none), e.g. the drafts a frame's
    correction was carried to."""
    return [labels.public(r) for r in labels.submit_many(session, body.label_ids, actor=user.username,
                                                          actor_role=user.role)]


@router.post("/api/labels/{label_id}/submit", response_model=LabelPublic)
def submit_label(label_id: int, session: SessionDep, user: CurrentUser) -> LabelPublic:
    """Submit one's own draft for review (an admin may submit anyone's); a rejected label is corrected by a new
    version over it, not submitted again (409)."""
    return labels.public(labels.submit(session, labels.get(session, label_id), actor=user.username,
                                       actor_role=user.role))


@router.post("/api/labels/{label_id}/review", response_model=LabelPublic)
def review_label(label_id: int, body: ReviewCreate, session: SessionDep, user: CurrentUser) -> LabelPublic:
    """Accept or reject a submitted label (with a comment; required to reject); only the newest version of a
    media's labels can be reviewed (409 with ``latest`` otherwise)."""
    row = labels.review(session, labels.get(session, label_id), decision=body.decision, comment=body.comment,
                        certify=body.certify,
                        actor=user.username)
    return labels.public(row)


@router.get("/api/media/{media_id}/superpixels.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}})
def superpixels_png(media_id: int, session: SessionDep, state: StateDep) -> Response:
    """SLIC superpixels at a working size (<= 1024 px): RGB PNG, id = R + 256 G (computed once, cached)."""
    data = superpixels.png(state.storage, media.get(session, media_id))
    return Response(data, media_type="image/png", headers={"Cache-Control": IMMUTABLE})


@router.post("/api/media/{media_id}/assist/grabcut", response_class=Response,
             responses={200: {"content": {"image/png": {}}, "description": "grey PNG of the image's size, 255 = "
                              "selected; X-Assist-Seed says how it was seeded, X-Assist-Pixels how many"},
                        409: {"description": "no finished prediction"}, 422: {"description": "a bad box or point"}})
def grabcut(media_id: int, body: GrabCutRequest, session: SessionDep, state: StateDep, user: CurrentUser) -> Response:
    """GrabCut (OpenCV) of the object in ``box``, seeded by the latest prediction's class probabilities and the
    ``fg``/``bg`` scribbles: the editor's box tool (it paints the mask as one undoable command). One call per
    user at a time (429), a few at once in all (503 when busy)."""
    row = media.get(session, media_id)
    png, cut = assist.grabcut_png(state.storage, row, media.latest_prediction(row), body.box, body.fg, body.bg,
                                  caller=user.id)
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-store", "X-Assist-Seed": cut.seed,
                                                          "X-Assist-Pixels": str(int(cut.mask.sum()))})


@router.get("/api/exports/labels.zip", response_class=StreamingResponse,
            responses={200: {"content": {"application/zip": {}}}})
def export_labels(session: SessionDep, state: StateDep,
                  flight: Annotated[int | None, Query(description="one flight (default: all)")] = None
                  ) -> StreamingResponse:
    """Accepted labels as a deterministic zip: images/, labels/, class_dict.csv, manifest.json, coco.json.

    Built in an unnamed temp file of the data dir and streamed from there (one image in memory at a time)."""
    state.settings.temp_dir.mkdir(parents=True, exist_ok=True)
    out = tempfile.TemporaryFile(dir=state.settings.temp_dir)
    try:
        exports.write_zip(out, session, state.storage, flight)
        size = out.tell()
        out.seek(0)
    except BaseException:
        out.close()
        raise
    name = f"labels-flight{flight}.zip" if flight is not None else "labels.zip"
    return StreamingResponse(iter(partial(out.read, 1 << 20), b""), media_type="application/zip",
                             background=BackgroundTask(out.close),
                             headers={"Content-Disposition": f'attachment; filename="{name}"',
                                      "Content-Length": str(size)})
