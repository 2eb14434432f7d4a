"""An orthomosaic's windows fanned out to Celery workers (``GROUNDRISK_QUEUE=celery``): ``groundrisk predict
ORTHO.tif`` sends one task per window (:func:`fan_out`) and merges the windows into its COGs as they come back;
every ``groundrisk worker`` runs them (:func:`register`) beside its jobs, on the same queue.

A task carries the run's :func:`app.geo.orthomosaic.recipe` (the raster's path, the model file and its sha256,
the table, rule, buffers and zone parameters), the window and a folder beside the outputs: the worker reads its
window from the raster, computes it with :func:`app.geo.orthomosaic.assess_window` and writes the result there
(``N.npz``, atomically; a failure as ``N.error``). So the workers must see the raster and the output folder at the
same paths (one machine, or a shared file system, like the data dir they share with the server) and hold the
model file; the merge is the single process's, so the outputs are the same. The folder is removed at the end; a
task whose folder is gone (its run ended) does nothing.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import rasterio
from rasterio.windows import Window

from app.config import Settings
from app.errors import DomainError
from app.geo.orthomosaic import WindowResult, WindowRunner, assess_window, from_recipe
from app.geo.raster import gdal_env

if TYPE_CHECKING:
    from celery import Celery

log = logging.getLogger(__name__)

TASK = "groundrisk.orthomosaic_window"
POLL_S = 0.05
PING_S = 1.0


class FanOutError(DomainError):
    """The fan-out could not run (no worker answers) or a window failed on its worker; the message says which."""


def _window(w: Window) -> list[int]:
    return [int(w.col_off), int(w.row_off), int(w.width), int(w.height)]


def fan_out(app: Celery, recipe: dict, out_dir: Path, stale_s: float) -> WindowRunner:
    """The :data:`~app.geo.orthomosaic.WindowRunner` that sends every window to the workers behind ``app``
    (``app.jobs.celery_tasks.celery_app``: its default queue) and yields each result as it is written;
    :class:`FanOutError` when no worker answers a ping, when a window failed, or when none came back for
    ``stale_s`` seconds."""

    def run(path: Path, pairs: list[tuple[Window, Window]]) -> Iterator[WindowResult]:
        parts = Path(tempfile.mkdtemp(prefix=f".{Path(path).stem}.windows-", dir=out_dir))
        try:
            if not app.control.ping(timeout=PING_S):
                raise FanOutError(f"GROUNDRISK_QUEUE=celery: no groundrisk worker answers on {app.conf.broker_url} "
                                  "(start one, or unset GROUNDRISK_QUEUE to run here)")
            for n, (core, read) in enumerate(pairs):
                app.send_task(TASK, args=[recipe, n, _window(core), _window(read), str(parts)])
            yield from _collect(parts, len(pairs), stale_s)
        finally:
            shutil.rmtree(parts, ignore_errors=True)

    return run


def _collect(parts: Path, total: int, stale_s: float) -> Iterator[WindowResult]:
    """The results written to ``parts`` as they appear (each file removed once read)."""
    pending, last = set(range(total)), time.monotonic()
    while pending:
        for n in sorted(pending):
            if (failed := parts / f"{n}.error").exists():
                raise FanOutError(f"window {n + 1} of {total} failed on its worker: {failed.read_text()}")
            if (done := parts / f"{n}.npz").exists():
                one = WindowResult.load(done)
                done.unlink()
                pending.discard(n)
                last = time.monotonic()
                yield one
        if pending and time.monotonic() - last > stale_s:
            raise FanOutError(f"no window came back for {stale_s:g} s ({len(pending)} of {total} left): are the "
                              "workers alive, and do they see the raster and the output folder?")
        time.sleep(POLL_S)


@lru_cache(maxsize=2)
def _loaded(recipe_key: str, threads: int | None):
    """The recipe's segmenter, table, rule, buffers and zone parameters, loaded once per worker process."""
    return from_recipe(json.loads(recipe_key), threads)


def run_window(settings: Settings, recipe: dict, n: int, core: list[int], read: list[int], parts: Path) -> None:
    """One window of a fanned-out run, written to ``parts`` (a failure as ``N.error``, never raised)."""
    if not parts.is_dir():
        log.info("window %d: its run has ended, skipped", n)
        return
    try:
        key = json.dumps({k: v for k, v in recipe.items() if k != "path"}, sort_keys=True)
        run = _loaded(key, settings.threads)
        with gdal_env(), rasterio.open(recipe["path"]) as src:
            one = assess_window(src, n, Window(*core), Window(*read), *run)
        one.worker = f"{socket.gethostname()}-{os.getpid()}"
        one.save(parts / f"{n}.npz")
    except Exception as exc:  # noqa: BLE001 (the run that sent it reports it)
        log.warning("window %d failed: %s", n, exc)
        if parts.is_dir():
            tmp = parts / f"{n}.error.part"
            tmp.write_text(f"{type(exc).__name__}: {exc}"[:2000])
            tmp.replace(parts / f"{n}.error")


def register(app: Celery, settings: Settings) -> None:
    """Add the window task to a ``groundrisk worker``'s Celery app."""

    @app.task(name=TASK)
    def orthomosaic_window(recipe: dict, n: int, core: list[int], read: list[int], parts: str) -> None:
        run_window(settings, recipe, n, core, read, Path(parts))
