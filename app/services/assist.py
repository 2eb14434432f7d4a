"""The editor's assisted tools as a service: each GrabCut call (:mod:`app.maps.assist`) runs on a finished
prediction, in one of :data:`GRABCUT`'s slots: :data:`CONCURRENCY` at once in the process and one per user (a
16-call burst on a 24 Mpx image cost 4 GB and made other users wait 24 s).
"""

from __future__ import annotations

from collections.abc import Sequence

from app import models
from app.errors import Conflict
from app.maps.assist import Cut, Point, check_request, cut_png
from app.services.limits import Gate
from app.storage import Storage
from app.vocabulary import JobStatus

CONCURRENCY = 2
GRABCUT = Gate("running GrabCut for others", CONCURRENCY, wait_s=10.0, per_key=1)
"""At most :data:`CONCURRENCY` GrabCut calls at once (the next waits up to 10 s, then 503), one per user (429)."""


def grabcut_png(storage: Storage, media: models.Media, pred: models.Prediction | None, box: Sequence[float],
                fg: Sequence[Point] = (), bg: Sequence[Point] = (), *, caller: object = None) -> tuple[bytes, Cut]:
    """:func:`app.maps.assist.cut_png` of ``box`` on ``media`` seeded by the finished prediction ``pred``'s
    stored probabilities, run in one of :data:`GRABCUT`'s slots, ``caller``'s (a user id) only one."""
    check_request(media.width, media.height, box, fg, bg)  # refuse before decoding anything
    if pred is None or pred.status != JobStatus.DONE:
        raise Conflict(f"media {media.id} has no finished prediction ({pred.status if pred else 'none'})")
    with GRABCUT.slot(caller):
        return cut_png(storage, media, pred.probs_sha256, box, fg, bg)
