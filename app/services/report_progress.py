"""How far a report being built has got (issue 38: a flight's first report computes every image's maps and zones
and takes seconds per image). The report request names a token of the caller's choosing; :func:`gather
<app.services.reports.gather>` calls the tracker's callback after each media, then the route for its rendering
stages, and the caller's page polls the tracker by the same token. In-process and in memory: a build is tracked
by the server process that runs it, the newest :data:`KEEP` builds, each visible only to the user who started it.
"""

from __future__ import annotations

import re
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from app.services.errors import Invalid

KEEP = 256
"""How many builds are remembered (the oldest go first)."""
TOKEN = re.compile(r"[A-Za-z0-9_-]{8,64}")
"""What a client's token looks like (a random id it made)."""

Step = Callable[[int, int, str], None]
"""``step(done, total, stage)``: ``done`` of ``total`` parts built; ``stage`` says what is being done."""


class ReportProgress:
    """Builds by (user id, token): ``done``, ``total``, ``stage``, ``finished``, seconds from the start (to the
    end, once finished)."""

    def __init__(self, keep: int = KEEP):
        self._lock = threading.Lock()
        self._builds: OrderedDict[tuple[int, str], dict] = OrderedDict()
        self._keep = keep

    def start(self, owner: int, token: str) -> Step:
        """Track a new build of ``owner``'s under ``token``; returns its step callback."""
        if not TOKEN.fullmatch(token):
            raise Invalid("progress: a token of 8 to 64 letters, digits, '-' or '_'")
        key = (owner, token)
        with self._lock:
            self._builds.pop(key, None)
            self._builds[key] = {"done": 0, "total": 0, "stage": "reading the flight", "finished": False,
                                 "started": time.monotonic()}
            while len(self._builds) > self._keep:
                self._builds.popitem(last=False)

        def step(done: int, total: int, stage: str) -> None:
            with self._lock:
                if key in self._builds:
                    self._builds[key].update(done=done, total=total, stage=stage)
        return step

    def finish(self, owner: int, token: str, stage: str = "done") -> None:
        with self._lock:
            build = self._builds.get((owner, token))
            if build is not None:
                build.update(finished=True, stage=stage, ended=time.monotonic())

    def get(self, owner: int, token: str) -> dict:
        """The build's state, ``started`` True; where none of ``owner``'s is tracked under ``token`` (not started
        yet: the page polls from its click on, or forgotten) ``started`` False and nothing done (an answer, not a
        404: a poll that comes first is not an error)."""
        with self._lock:
            build = self._builds.get((owner, token))
            if build is None:
                return {"started": False, "done": 0, "total": 0, "stage": "waiting for the build to start",
                        "finished": False, "elapsed_s": 0.0}
            return {k: v for k, v in build.items() if k not in ("started", "ended")} | {
                "started": True, "elapsed_s": round(build.get("ended", time.monotonic()) - build["started"], 1)}
