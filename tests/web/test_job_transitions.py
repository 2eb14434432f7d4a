"""The Job owns its status (issue 15): every change goes through ``app.services.jobs.transition_where`` (one job:
``transition``), which allows only the moves of ``jobs.TRANSITIONS``, mirrors them on the prediction and refuses
a job that another session moved meanwhile; a job of a kind without a runner fails, and the worker goes on.
On a real database file (the migrated template's copy)."""

from __future__ import annotations

import itertools

import pytest

from app import models
from app.db import make_engine, make_session_factory
from app.jobs.worker import run_job
from app.services import job_kinds, jobs
from app.services.job_kinds import JobSpec, Runtime
from app.services.predictions import ModelHandle
from app.storage import Storage
from app.vocabulary import JobStatus
from tests.web.conftest import make_settings

S = JobStatus
ALLOWED = sorted((frm, to) for frm, tos in jobs.TRANSITIONS.items() for to in tos)
REFUSED = sorted((frm, to) for frm, to in itertools.product(S, S) if to not in jobs.TRANSITIONS[frm])


@pytest.fixture(scope="module")
def settings(tmp_path_factory, template_db):
    return make_settings(tmp_path_factory.mktemp("transitions") / "data", template_db, None)


@pytest.fixture(scope="module")
def session_factory(settings):
    engine = make_engine(settings.database_url)
    yield make_session_factory(engine)
    engine.dispose()


def new_job(session_factory, status: JobStatus, kind: str = "predict") -> int:
    """A job in ``status`` on a media of its own, with its prediction in the same status; returns its id."""
    with session_factory() as s:
        media = models.Media(flight=models.Flight(name="t"), filename="a.jpg", mime="image/jpeg", width=4, height=4,
                             size_bytes=1, sha256="0" * 64)
        pred = models.Prediction(media=media, status=status)
        job = models.Job(kind=kind, status=status, media=media, prediction=pred,
                         error="earlier" if status == S.FAILED else None)
        s.add(job)
        s.commit()
        return job.id


def statuses(session_factory, job_id: int) -> tuple:
    with session_factory() as s:
        job = s.get(models.Job, job_id)
        return job.status, job.prediction.status, job.error, job.prediction.error, job.finished_at


def test_the_table_names_every_status_and_only_done_and_cancelled_are_final():
    assert set(jobs.TRANSITIONS) == set(S)
    assert [status for status, tos in jobs.TRANSITIONS.items() if not tos] == [S.DONE, S.CANCELLED]
    assert jobs.sources(S.RUNNING) == (S.QUEUED,)
    assert set(jobs.sources(S.QUEUED)) == {S.RUNNING, S.FAILED}


@pytest.mark.parametrize(("frm", "to"), ALLOWED, ids=[f"{f}->{t}" for f, t in ALLOWED])
def test_an_allowed_move_is_made_and_mirrored_on_the_prediction(session_factory, frm, to):
    job_id = new_job(session_factory, frm)
    with session_factory() as s:
        job = s.get(models.Job, job_id)
        pred = job.prediction  # loaded: the session's copy follows the move too
        jobs.transition(s, job, to, error="boom" if to == S.FAILED else None)
        assert (job.status, pred.status) == (to, to)
        s.commit()
    status, pred_status, error, pred_error, finished_at = statuses(session_factory, job_id)
    assert (status, pred_status) == (to, to)
    assert (error, pred_error) == (("boom", "boom") if to == S.FAILED else (None, None))
    assert (finished_at is not None) == (to in jobs.ENDED)


@pytest.mark.parametrize(("frm", "to"), REFUSED, ids=[f"{f}->{t}" for f, t in REFUSED])
def test_a_refused_move_raises_and_changes_nothing(session_factory, frm, to):
    job_id = new_job(session_factory, frm)
    before = statuses(session_factory, job_id)
    with session_factory() as s:
        job = s.get(models.Job, job_id)
        with pytest.raises(jobs.InvalidTransition, match=f"job {job_id} is {frm}; a {frm} job cannot become {to}"):
            jobs.transition(s, job, to, error="boom")
        s.commit()
    assert statuses(session_factory, job_id) == before


def test_a_move_the_table_refuses_is_refused_before_any_query(session_factory):
    with session_factory() as s, pytest.raises(jobs.InvalidTransition, match="a done job cannot become queued"):
        jobs.transition_where(s, S.QUEUED, models.Job.id > 0, frm=S.DONE)
    with session_factory() as s, pytest.raises(ValueError, match="needs its error"):
        jobs.transition_where(s, S.FAILED, models.Job.id > 0)


def test_a_job_moved_by_another_session_is_not_overwritten(session_factory):
    """The session's copy says running; the database says otherwise: the guarded UPDATE goes by the database."""
    job_id = new_job(session_factory, S.RUNNING)
    with session_factory() as worker:
        job = worker.get(models.Job, job_id)
        with session_factory() as api:  # a cancel arrives while the job runs
            jobs.transition(api, api.get(models.Job, job_id), S.CANCELLING, frm=S.RUNNING)
            api.commit()
        assert job.status == S.RUNNING  # the worker's stale copy
        with pytest.raises(jobs.InvalidTransition, match=f"job {job_id} is cancelling; a cancelling job cannot "
                                                         "become queued"):
            jobs.transition(worker, job, S.QUEUED, frm=S.RUNNING)  # a shutdown may not re-queue it
        assert job.status == S.CANCELLING
        jobs.stop(worker, job, "at frame 3", shutdown=True)  # so it ends cancelled
    assert statuses(session_factory, job_id)[:2] == (S.CANCELLED, S.CANCELLED)

    job_id = new_job(session_factory, S.QUEUED)
    with session_factory() as api:
        job = api.get(models.Job, job_id)
        with session_factory() as worker:  # claimed between the cancel's read and its write
            jobs.transition(worker, worker.get(models.Job, job_id), S.RUNNING)
            worker.commit()
        with pytest.raises(jobs.InvalidTransition, match=f"job {job_id} is running, not queued; it was not made "
                                                         "cancelled"):
            jobs.transition(api, job, S.CANCELLED, frm=S.QUEUED)  # allowed from running, but not asked for
    assert statuses(session_factory, job_id)[:2] == (S.RUNNING, S.RUNNING)

    job_id = new_job(session_factory, S.RUNNING)
    with session_factory() as worker:
        job = worker.get(models.Job, job_id)
        with session_factory() as sweep:  # another worker's sweep took it for abandoned
            assert jobs.requeue_interrupted(sweep) >= 1
        with pytest.raises(jobs.InvalidTransition, match=f"job {job_id} is queued; a queued job cannot become done"):
            jobs.finish(worker, job)
        worker.rollback()
        with pytest.raises(jobs.InvalidTransition):
            jobs.fail(worker, job, "late")
    assert statuses(session_factory, job_id)[:2] == (S.QUEUED, S.QUEUED)


def test_the_bulk_moves_touch_only_their_status(session_factory):
    running, cancelling, queued = (new_job(session_factory, st) for st in (S.RUNNING, S.CANCELLING, S.QUEUED))
    with session_factory() as s:
        assert jobs.requeue_interrupted(s) >= 1
        assert jobs.cancel_abandoned(s) >= 1
    assert statuses(session_factory, running)[:2] == (S.QUEUED, S.QUEUED)
    assert statuses(session_factory, cancelling)[:2] == (S.CANCELLED, S.CANCELLED)
    assert statuses(session_factory, queued)[:2] == (S.QUEUED, S.QUEUED)


def runtime(settings, session_factory) -> Runtime:
    return Runtime(settings, session_factory, Storage(settings.files_dir), ModelHandle(None, "no model (tests)"))


def drain(rt: Runtime, job_id: int) -> None:
    """Run queued jobs until ``job_id`` has been run (earlier tests leave queued ones, of no kind that runs here)."""
    while (ran := run_job(rt)) is not None and ran != job_id:
        pass
    assert ran == job_id


def test_a_job_of_an_unknown_kind_fails_clearly_and_the_worker_goes_on(settings, session_factory):
    job_id = new_job(session_factory, S.QUEUED, kind="from-the-future")
    drain(runtime(settings, session_factory), job_id)
    status, pred_status, error, _, _ = statuses(session_factory, job_id)
    assert (status, pred_status) == (S.FAILED, S.FAILED)
    assert error == "no runner for job kind 'from-the-future' (known: ortho, predict, retrain, video)"
    with pytest.raises(job_kinds.UnknownKind):
        job_kinds.spec("from-the-future")
    with pytest.raises(ValueError, match="already has a runner"):
        job_kinds.index((*job_kinds.SPECS, JobSpec("predict", lambda *a: None, lanes=("images",))))


def test_a_failure_after_another_worker_took_the_job_leaves_it_to_that_worker(settings, session_factory,
                                                                              monkeypatch):
    def taken_then_crash(session, job, rt, stopping):
        with rt.session_factory() as other:  # its heartbeat was stale: another worker's sweep re-queued it
            jobs.requeue_interrupted(other)
        raise RuntimeError("lost the database")

    monkeypatch.setitem(job_kinds.KINDS, "test-taken", JobSpec("test-taken", taken_then_crash, lanes=("images",)))
    job_id = new_job(session_factory, S.QUEUED, kind="test-taken")
    drain(runtime(settings, session_factory), job_id)
    status, pred_status, error, _, _ = statuses(session_factory, job_id)
    assert (status, pred_status, error) == (S.QUEUED, S.QUEUED, None)
