"""Videos: frames, timeline, annotated video and shares; a frame's correction carried to the neighbouring
sampled frames as drafts. Each sampled frame is a media (kind ``frame``): its image, layers, data and labels are
the media endpoints (routes/media, routes/labels). (Re)processing with sampling/memory options is POST
/api/media/{id}/process (routes/media); cancel is POST /api/jobs/{id}/cancel (routes/jobs)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field

from app.deps import CurrentUser, SessionDep, StateDep
from app.maps import layers
from app.risk.buffers import BufferName, buffers_by_name
from app.risk.decision import RuleName, rule_by_name
from app.schemas import FramePublic, VideoRunPublic
from app.services import job_kinds, media, risk_tables
from app.services.video import frames
from app.services.video import outputs as video_outputs
from app.services.video import runs as video_runs
from app.vocabulary import JobStatus

router = APIRouter(tags=["video"])


@router.get("/api/media/{media_id}/frames", response_model=list[FramePublic])
def list_frames(media_id: int, session: SessionDep) -> list[FramePublic]:
    """The sampled frames of the latest analysis (while it runs: those finished so far)."""
    found = video_runs.latest_run(session, video_runs.get_video(session, media_id))
    return [] if found is None else [FramePublic.model_validate(f) for f in video_runs.frames(session, found[0].id)]


@router.get("/api/media/{media_id}/timeline.json")
def timeline(media_id: int, session: SessionDep, state: StateDep, table: int | None = None,
             rule: RuleName = "conservative", buffers: BufferName = "default") -> dict:
    """What the timeline page draws: the video, the latest run (options, status, job), its frames with raw
    and remembered level shares, the run summary, the output URLs (null until the run is done) and the frames
    with labels, sampled in this or an earlier run (``corrections``: media id, frame index and time, newest label
    version and state, ``position`` in this run or null when detached: this run does not sample that frame).

    Each frame's ``raw_shares`` are the run's (its table, its rule); ``level_shares`` are the model's map of the
    frame under the risk table version ``table`` (default: the default table), the decision ``rule`` and the
    safety ``buffers`` (the viewer's selectors; the frame's risk layer and readout data under the same query
    agree), and ``shares_rule`` says which rule they are under (argmax where the frame stored no probabilities)."""
    row = video_runs.get_video(session, media_id)
    table = risk_tables.resolve(session, table)
    out = {"media": media.public(row, table).model_dump(mode="json"),
           "run": None, "frames": [], "summary": None, "files": None, "corrections": []}
    found = video_runs.latest_run(session, row)
    if found is None:
        return out
    pred, run = found
    out["run"] = VideoRunPublic.model_validate(run).model_dump(mode="json") | {
        "status": pred.status, "job": job_kinds.public(session, pred.job).model_dump(mode="json") if pred.job else None,
        "model_name": pred.model_name, "model_version": pred.model_version, "error": pred.error}
    run_frames = video_runs.frames(session, pred.id)
    shares = layers.frame_shares(state.storage, run_frames, table, rule_by_name(rule),
                                 buffers_by_name(buffers))
    out["frames"] = [FramePublic.model_validate(f).model_dump(mode="json")
                     | {"level_shares": list(s.level_shares), "uncertain_share": sum(s.uncertain),
                        "shares_rule": s.rule_name}
                     for f, s in zip(run_frames, shares, strict=True)]
    out["table_id"] = table.id
    out["summary"] = video_runs.shown_summary(run.summary)
    out["corrections"] = frames.corrections(session, row.id, run_frames)
    if pred.status == JobStatus.DONE:
        out["files"] = {name: f"/api/media/{row.id}/{name}?p={pred.id}" for name in video_outputs.OUTPUTS}
    return out


def _output(media_id: int, name: str, session: SessionDep, state: StateDep) -> FileResponse:
    path, mime = video_outputs.output_file(state.storage, session, video_runs.get_video(session, media_id), name)
    stem = media.get(session, media_id).filename.rsplit(".", 1)[0]
    return FileResponse(path, media_type=mime, filename=f"{stem}.{name}", content_disposition_type="inline",
                        headers={"Cache-Control": "no-cache"})


@router.get("/api/media/{media_id}/annotated.mp4", response_class=FileResponse,
            responses={200: {"content": {"video/mp4": {}}}, 409: {"description": "no finished analysis"}})
def annotated_video(media_id: int, session: SessionDep, state: StateDep) -> FileResponse:
    """The annotated video (H.264, raw and remembered risk side by side, legend, timestamp) of the latest run."""
    return _output(media_id, "annotated.mp4", session, state)


@router.get("/api/media/{media_id}/shares.csv", response_class=FileResponse,
            responses={200: {"content": {"text/csv": {}}}, 409: {"description": "no finished analysis"}})
def shares_csv(media_id: int, session: SessionDep, state: StateDep) -> FileResponse:
    """Per-frame raw and remembered level shares of the latest run, one row per sampled frame."""
    return _output(media_id, "shares.csv", session, state)


@router.get("/api/media/{media_id}/shares.json", response_class=FileResponse,
            responses={409: {"description": "no finished analysis"}})
def shares_json(media_id: int, session: SessionDep, state: StateDep) -> FileResponse:
    """The run summary and per-frame shares as JSON (the pipeline's shares.json)."""
    return _output(media_id, "shares.json", session, state)


class PropagateOptions(BaseModel):
    """Body of POST /api/media/{id}/propagate (one field, kept beside its route)."""

    model_config = ConfigDict(extra="forbid")
    span: int = Field(default=2, ge=1, le=frames.MAX_SPAN,
                      description="sampled frames before and after the frame to carry the correction to")


@router.post("/api/media/{media_id}/propagate",
             responses={409: {"description": "no label to carry, or the video's analysis is still going"},
                        422: {"description": "not a sampled video frame"}})
def propagate(media_id: int, session: SessionDep, state: StateDep, user: CurrentUser,
              options: PropagateOptions | None = None) -> dict:
    """Carry the newest label of a frame media to up to ``span`` sampled frames before and after it, each
    warped by the homography from this frame to it, as draft labels by the caller where the alignment is good
    enough; per neighbour ``status`` saved or skipped with the ``reason`` (poor alignment, already labelled)."""
    span = (options or PropagateOptions()).span
    return frames.propagate(session, state.storage, media_id, span=span, actor=user.username)
