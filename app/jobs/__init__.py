"""Background jobs: the registry of job kinds (``registry``: kind -> runner), one module per kind where its runner
lives and registers itself (``predict``, ``video``, ``retrain``), the embedded worker's lanes (``worker``), Celery
workers (``celery_tasks``) and the server's queue (``queue``: which of the two, woken by the routes).

The job's row and its status are the services layer's (``app.services.jobs``: claim, progress, finish, the one
``transition`` function); this layer claims jobs and runs them. Importing the package registers every kind (the
imports below), so the worker and Celery find each runner with ``registry.runner_for(job.kind)``.
"""

from app.jobs import predict, retrain, video  # noqa: F401  (each registers its kind's runner)
