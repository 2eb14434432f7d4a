"""The background retraining job started from the UI (admin): one run at a time, in its own thread and
session; its state is kept in memory (the result itself is a registered model version with metrics)."""

from __future__ import annotations

import logging
import threading
from datetime import UTC, datetime
from pathlib import Path

log = logging.getLogger(__name__)


class RetrainWorker:
    def __init__(self, session_factory, storage, data_dir: Path, threads: int | None = None):
        self.session_factory, self.storage, self.data_dir, self.threads = session_factory, storage, data_dir, threads
        self._lock = threading.Lock()
        self.status: dict = {"state": "idle"}
        self._thread: threading.Thread | None = None

    def start(self, *, actor: str, epochs: int, max_minutes: float, flight_id: int | None, data_root: str) -> dict:
        with self._lock:
            if self.status["state"] == "running":
                return self.status
            stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
            out = self.data_dir / "models" / f"retrain-{stamp}"
            self.status = {"state": "running", "started_at": stamp, "actor": actor, "out": str(out)}
            args = dict(actor=actor, epochs=epochs, max_minutes=max_minutes, flight_id=flight_id, data_root=data_root,
                        out=out)
            self._thread = threading.Thread(target=self._run, kwargs=args, name="groundrisk-retrain", daemon=True)
            self._thread.start()
            return self.status

    def _run(self, *, actor, epochs, max_minutes, flight_id, data_root, out) -> None:
        from app.services.errors import ServiceError
        from app.services.retraining import RetrainOptions, retrain

        try:
            with self.session_factory() as session:
                opts = RetrainOptions(out_dir=out, data_root=data_root, epochs=epochs, max_minutes=max_minutes,
                                      threads=self.threads, flight_id=flight_id)
                result = retrain(session, self.storage, opts, actor=actor)
            self.status = {**self.status, "state": "done", "model_version": result["model_version"]}
        except ServiceError as exc:
            self.status = {**self.status, "state": "failed", "error": exc.detail}
        except Exception as exc:  # reported in the UI; the log has the traceback
            log.exception("retrain failed")
            self.status = {**self.status, "state": "failed", "error": str(exc) or type(exc).__name__}

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)
