"""Jobs: GET /api/jobs/{id}, POST /api/jobs/{id}/retry, POST /api/jobs/{id}/cancel."""

from __future__ import annotations

from fastapi import APIRouter

from app.deps import CurrentUser, SessionDep, StateDep
from app.schemas import JobPublic
from app.services import jobs

router = APIRouter(prefix="/api/jobs", tags=["jobs"])


@router.get("/{job_id}", response_model=JobPublic)
def get_job(job_id: int, session: SessionDep) -> JobPublic:
    """The job; a queued one says how many jobs its lane runs first (``queue_position``)."""
    return jobs.public(session, jobs.get(session, job_id))


@router.post("/{job_id}/retry", response_model=JobPublic)
def retry_job(job_id: int, session: SessionDep, state: StateDep, user: CurrentUser) -> JobPublic:
    job = JobPublic.model_validate(jobs.retry(session, job_id, actor=user.username, role=user.role))
    state.worker.wake(job.id)
    return job


@router.post("/{job_id}/cancel", response_model=JobPublic)
def cancel_job(job_id: int, session: SessionDep, user: CurrentUser) -> JobPublic:
    """Cancel a video or retrain job: a queued one at once, a running one at its next step (a video before its
    next frame, its finished frames stay; a retrain before its next iteration, no model is registered)."""
    return JobPublic.model_validate(jobs.cancel(session, job_id, actor=user.username, role=user.role))
