"""An orthomosaic's windows fanned out to Celery workers (``GROUNDRISK_QUEUE=celery``): ``groundrisk predict
ORTHO.tif`` and the server's ``ortho`` job on a ``groundrisk worker`` (:func:`for_jobs`) send one task per window
(:func:`fan_out`) and merge the windows into their COGs as they come back; every ``groundrisk worker`` runs them
(:func:`register`) beside its jobs, on the same queue.

A task carries the run's :func:`app.geo.orthomosaic.recipe` (the raster's path, the model file and its sha256,
the table, rule, buffers and zone parameters), the window and a folder beside the outputs: the worker claims the
window (``N.claim``, created exclusively: whoever creates it first computes the window, anyone else skips it),
reads it from the raster, computes it with :func:`app.geo.orthomosaic.assess_window` and writes the result there
(``N.npz``, atomically, naming the host and process that computed it; a failure as ``N.error``). So the workers
must see the raster and the output folder at the same paths (one machine, or a shared file system, like the data
dir they share with the server) and hold the model file; the merge is the single process's, so the outputs are
the same. The folder is removed at the end; a task whose folder is gone (its run ended) does nothing.

An ``ortho`` job waits for its windows in a worker slot of its own, so with no other free slot (one worker of
concurrency 1, or every other slot busy with long jobs) its tasks would never run and the job would wait for
ever. It therefore works too: whenever no result is ready, the job claims the highest window nobody claimed
and computes it itself with its own loaded model (workers take the tasks from the lowest), then looks again.
With no other slot it computes every window itself (as a run without Celery does; the tasks left in the
queue find their folder gone and cost a message each); with others, the windows are shared between it and
them. Only a window claimed by a worker that then never writes it makes the job wait: after ``stale_s``
seconds without a window it fails, as the command line's fan-out does.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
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


def _me() -> str:
    """This process, as a window's result names who computed it."""
    return f"{socket.gethostname()}-{os.getpid()}"


def _claim(parts: Path, n: int) -> bool:
    """Whether this process takes window ``n`` (``N.claim`` created exclusively, naming it); False when another
    has; FileNotFoundError when the folder is gone (the run ended)."""
    try:
        fd = os.open(parts / f"{n}.claim", os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        f.write(_me())
    return True


def fan_out(app: Celery, recipe: dict, out_dir: Path, stale_s: float, here: tuple | None = None) -> WindowRunner:
    """The :data:`~app.geo.orthomosaic.WindowRunner` that sends every window to the workers behind ``app``
    (``app.jobs.celery_tasks.celery_app``: its default queue) and yields each result as it is written;
    :class:`FanOutError` when no worker answers a ping, when a window failed, or when none came back for
    ``stale_s`` seconds. With ``here`` (the run's segmenter, table, rule, buffers and zone parameters, loaded:
    a job in a worker slot), no ping, and this process computes the windows nobody has claimed whenever no
    result is ready (module docstring)."""

    def run(path: Path, pairs: list[tuple[Window, Window]]) -> Iterator[WindowResult]:
        parts = Path(tempfile.mkdtemp(prefix=f".{Path(path).stem}.windows-", dir=out_dir))
        try:
            if here is None and not app.control.ping(timeout=PING_S):
                raise FanOutError(f"GROUNDRISK_QUEUE=celery: no groundrisk worker answers on {app.conf.broker_url} "
                                  "(start one, or unset GROUNDRISK_QUEUE to run here)")
            for n, (core, read) in enumerate(pairs):
                app.send_task(TASK, args=[recipe, n, _window(core), _window(read), str(parts)])
            if here is None:
                yield from _collect(parts, len(pairs), stale_s)
                return
            with gdal_env(), rasterio.open(path) as src:
                yield from _collect(parts, len(pairs), stale_s, _computing_here(src, pairs, parts, here))
        finally:
            shutil.rmtree(parts, ignore_errors=True)

    return run


def for_jobs(app: Celery, stale_s: float) -> Callable[[dict, Path, tuple], WindowRunner]:
    """What a ``groundrisk worker`` hands its ``ortho`` jobs (``Runtime.fan_out``): ``(recipe, out_dir, here)``
    to :func:`fan_out` on ``app``, the job computing windows too."""
    return lambda recipe, out_dir, here: fan_out(app, recipe, out_dir, stale_s, here)


def _computing_here(src, pairs: list[tuple[Window, Window]], parts: Path,
                    here: tuple) -> Callable[[set[int]], WindowResult | None]:
    """``take(pending)``: the highest pending window nobody has claimed, claimed and computed in this process
    (on the open raster ``src``); None when every pending window is claimed."""

    def take(pending: set[int]) -> WindowResult | None:
        for n in sorted(pending, reverse=True):
            if _claim(parts, n):
                core, read = pairs[n]
                one = assess_window(src, n, core, read, *here)
                one.worker = _me()
                return one
        return None

    return take


def _collect(parts: Path, total: int, stale_s: float,
             take: Callable[[set[int]], WindowResult | None] | None = None) -> Iterator[WindowResult]:
    """The results written to ``parts`` as they appear (each file removed once read); with ``take``, a window
    computed here whenever none is ready."""
    pending, last = set(range(total)), time.monotonic()
    while pending:
        came = False
        for n in sorted(pending):
            if (failed := parts / f"{n}.error").exists():
                raise FanOutError(f"window {n + 1} of {total} failed on its worker: {failed.read_text()}")
            if (done := parts / f"{n}.npz").exists():
                one = WindowResult.load(done)
                done.unlink()
                pending.discard(n)
                came, last = True, time.monotonic()
                yield one
        if not came and take is not None and (one := take(pending)) is not None:
            pending.discard(one.n)
            last = time.monotonic()
            yield one
            continue
        if pending and time.monotonic() - last > stale_s:
            raise FanOutError(f"no window came back for {stale_s:g} s ({len(pending)} of {total} left): are the "
                              "workers alive, and do they see the raster and the output folder?")
        if not came:
            time.sleep(POLL_S)


@lru_cache(maxsize=2)
def _loaded(recipe_key: str, threads: int | None):
    """The recipe's segmenter, table, rule, buffers and zone parameters, loaded once per worker process."""
    return from_recipe(json.loads(recipe_key), threads)


def run_window(settings: Settings, recipe: dict, n: int, core: list[int], read: list[int], parts: Path) -> None:
    """One window of a fanned-out run, claimed and written to ``parts`` (a failure as ``N.error``, never raised);
    nothing when its run has ended or another process (the job that sent it) claimed it first."""
    try:
        if not _claim(parts, n):
            log.info("window %d: claimed by another process, skipped", n)
            return
    except FileNotFoundError:
        log.info("window %d: its run has ended, skipped", n)
        return
    try:
        key = json.dumps({k: v for k, v in recipe.items() if k != "path"}, sort_keys=True)
        run = _loaded(key, settings.threads)
        with gdal_env(), rasterio.open(recipe["path"]) as src:
            one = assess_window(src, n, Window(*core), Window(*read), *run)
        one.worker = _me()
        one.save(parts / f"{n}.npz")
        log.info("window %d computed by %s", n, one.worker)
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
