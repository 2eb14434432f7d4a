"""Jobs: GET /api/jobs/{id}, POST /api/jobs/{id}/retry, POST /api/jobs/{id}/cancel (each answers the job, a queued
one with its ``queue_position``)."""

from __future__ import annotations

from fastapi import APIRouter

from app.deps import CurrentUser, SessionDep
from app.schemas import JobPublic
from app.services import job_kinds, jobs

router = APIRouter(prefix="/api/jobs", tags=["jobs"])


@router.get("/{job_id}", response_model=JobPublic)
def get_job(job_id: int, session: SessionDep) -> JobPublic:
    """The job; a queued one says how many jobs its lane runs first (``queue_position``)."""
    return job_kinds.public(session, jobs.get(session, job_id))


@router.post("/{job_id}/retry", response_model=JobPublic)
def retry_job(job_id: int, session: SessionDep, user: CurrentUser) -> JobPublic:
    """Queue a failed job again (with its ``queue_position``)."""
    return job_kinds.public(session, job_kinds.retry(session, job_id, actor=user.username, role=user.role))


@router.post("/{job_id}/cancel", response_model=JobPublic)
def cancel_job(job_id: int, session: SessionDep, user: CurrentUser) -> JobPublic:
    """Cancel a video or retrain job: a queued one at once, a running one at its next step (a video before its
    next frame, its finished frames stay; a retrain before its next iteration, no model is registered)."""
    return job_kinds.public(session, job_kinds.cancel(session, job_id, actor=user.username, role=user.role))
