"""Background jobs: the embedded worker's lanes (``worker``), Celery workers (``celery_tasks``) and the server's
queue (``queue``: which of the two, told of new jobs once the session that queued them commits).

The job kinds (each one's runner, lanes, cancel and who may start it) are declared once in
``app.services.job_kinds``; the job's row and its status are the services layer's (``app.services.jobs``:
enqueue, claim, progress, finish, the one ``transition`` function); this layer claims jobs and runs them with
``job_kinds.spec(job.kind).run``.
"""
