"""Bounds on costly work done on a request (not in the job queue): :class:`Gate` lets at most ``concurrency``
callers in at once in this process (the others wait up to ``wait_s``, then :class:`Busy`, 503 with Retry-After)
and, per key (a user), at most ``per_key`` (the next is refused at once: :class:`TooMany`, 429).

Used for password hashing (``accounts``: argon2 takes a core and 64 MiB) and the editor's assisted tools
(GrabCut, superpixels: a full decode of the image each), so a flood of either cannot take every core and
gigabytes of memory from the other users.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Hashable, Iterator
from contextlib import contextmanager

from app.services.errors import ServiceError


class Busy(ServiceError):
    """Every slot of a :class:`Gate` stayed taken while the caller waited: try again later."""

    status_code = 503

    def __init__(self, what: str, retry_after: int = 5):
        super().__init__(f"The server is busy {what}: try again in {retry_after} s.", retry_after=retry_after)
        self.retry_after = retry_after


class TooMany(ServiceError):
    """The caller already has as many calls of this kind running as it may."""

    status_code = 429


class Gate:
    """At most ``concurrency`` holders at once (waiting up to ``wait_s``), at most ``per_key`` for one key."""

    def __init__(self, what: str, concurrency: int, wait_s: float, per_key: int | None = None):
        self.what, self.wait_s, self.per_key = what, wait_s, per_key
        self.concurrency = concurrency
        self._slots = threading.BoundedSemaphore(concurrency)
        self._held: Counter[Hashable] = Counter()
        self._lock = threading.Lock()

    @contextmanager
    def slot(self, key: Hashable = None) -> Iterator[None]:
        """Hold one slot for the block (for ``key``'s share when ``per_key`` is set)."""
        if self.per_key is not None:
            with self._lock:
                if self._held[key] >= self.per_key:
                    raise TooMany(f"{self.per_key} {self.what} at a time per user: wait for the one running")
                self._held[key] += 1
        try:
            if not self._slots.acquire(timeout=self.wait_s):
                raise Busy(self.what)
            try:
                yield
            finally:
                self._slots.release()
        finally:
            if self.per_key is not None:
                with self._lock:
                    self._held[key] -= 1
                    if not self._held[key]:
                        del self._held[key]
