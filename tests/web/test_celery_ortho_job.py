"""GROUNDRISK_QUEUE=celery fans an uploaded orthomosaic's ``ortho`` job out (issue 37 item 6): a real server and
real ``groundrisk worker`` processes on a real redis-server; the job, on one worker, sends its windows as Celery
tasks and computes the windows nobody has claimed while it waits (app/jobs/orthomosaic_tasks.py). With two
workers the windows are computed in both processes (each result names its host and process) and the layer COGs
are the pixels of a run without Celery; with one worker of concurrency 1 (no other slot for the tasks) the job
computes every window itself and finishes; a cancel stops it at a window, keeps no output, and the tasks left
in the queue do nothing."""

from __future__ import annotations

import re
import time
from dataclasses import replace
from pathlib import Path

import httpx
import numpy as np
import pytest
import rasterio

from app import models
from app.services import orthomosaics
from app.storage import Storage
from tests.geo.test_geo_orthomosaic import write_ortho
from tests.web.conftest import LiveServer, bearer, make_settings, wait_job
from tests.web.test_celery import redis_url, stack  # noqa: F401 (fixtures)

pytestmark = pytest.mark.celery

WINDOW_PX = 256
ORTHO_ENV = {"GROUNDRISK_ORTHO_MIN_PIXELS": "0", "GROUNDRISK_ORTHO_WINDOW_PX": str(WINDOW_PX)}


def upload_ortho(c: httpx.Client, tif: Path) -> dict:
    flight = c.post("/api/flights", json={"name": "ortho"}).json()["id"]
    with tif.open("rb") as f:
        r = c.post(f"/api/flights/{flight}/media", files=[("files", (tif.name, f, "image/tiff"))])
    assert r.status_code == 200, r.text
    (item,) = r.json()
    assert item["kind"] == "ortho", item
    return item


def layers(files_dir: Path, item: dict) -> dict[str, tuple[np.ndarray, tuple]]:
    """Each layer COG of the item's run: its band and its georeference, nodata and (risk) palette."""
    media = models.Media(id=item["id"], sha256=item["sha256"], width=item["width"], height=item["height"])
    out = {}
    for layer in orthomosaics.LAYERS:
        with rasterio.open(orthomosaics.output_path(Storage(files_dir), media, item["prediction"]["id"], layer)) as r:
            colours = r.colormap(1) if layer == "risk" else None
            out[layer] = r.read(1), (r.crs, r.transform, r.width, r.height, r.nodata, colours)
    return out


@pytest.fixture(scope="module")
def single(tmp_path_factory, template_db, tiny_model):
    """A 700 x 520 orthomosaic (3 x 3 windows of 256 px) and its run on a server without Celery (the embedded
    worker computes every window in one process): the tif, the job's result, its layers."""
    base = tmp_path_factory.mktemp("single")
    tif = write_ortho(base / "site.tif", 700, 520)
    settings = replace(make_settings(base / "data", template_db, tiny_model), ortho_min_pixels=0,
                       ortho_window_px=WINDOW_PX)
    with LiveServer(settings) as server, httpx.Client(base_url=server.url, timeout=60,
                                                      headers=bearer("analyst")) as c:
        item = upload_ortho(c, tif)
        job = wait_job(c.get, item["prediction"]["job"]["id"], timeout=120)
    assert job["status"] == "done", job
    assert job["result"]["windows"] == 9 and job["result"]["workers"] == {"this process": 9}
    return tif, job["result"], layers(settings.files_dir, item)


def run_on_stack(stack, tif: Path) -> tuple[dict, dict]:  # noqa: F811
    stack.serve()
    with stack.client() as c:
        item = upload_ortho(c, tif)
        job = wait_job(c.get, item["prediction"]["job"]["id"], timeout=120)
    assert job["status"] == "done", job
    return item, job


def pids(workers: dict[str, int]) -> dict[int, int]:
    """The job result's ``workers`` (``HOST-PID``: windows) by process id."""
    return {int(who.rsplit("-", 1)[1]): n for who, n in workers.items()}


def computed(log: Path) -> int:
    return len(re.findall(r"window \d+ computed by ", log.read_text()))


def skipped(log: Path) -> int:
    return len(re.findall(r"window \d+: (claimed by another process|its run has ended), skipped", log.read_text()))


def wait_for(what, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while not (got := what()):
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)
    return got


def assert_same_run(single, stack, item: dict, job: dict) -> None:  # noqa: F811
    _, result, expected = single
    got = layers(stack.settings.files_dir, item)
    for layer in orthomosaics.LAYERS:
        (a, meta_a), (b, meta_b) = expected[layer], got[layer]
        assert meta_a == meta_b, layer
        assert np.array_equal(a, b), f"{layer}: {int((a != b).sum())} pixels differ"
    drop = ("workers",)
    assert {k: v for k, v in job["result"].items() if k not in drop} == \
        {k: v for k, v in result.items() if k not in drop}
    assert not list(stack.settings.temp_dir.glob("ortho-*")), "the run's folder (and its windows') is removed"


def test_two_workers_share_an_uploaded_orthomosaics_windows_and_merge_the_single_process_cogs(stack, single):  # noqa: F811
    stack.extra_env = dict(ORTHO_ENV)
    workers = [stack.worker(), stack.worker()]
    item, job = run_on_stack(stack, single[0])
    assert_same_run(single, stack, item, job)

    by_pid = pids(job["result"]["workers"])
    assert sum(by_pid.values()) == 9
    assert set(by_pid) == {proc.pid for proc, _ in workers}, by_pid  # both worker processes computed windows
    ran_job = [log for _, log in workers if f"ran job {job['id']} " in log.read_text()]
    (other,) = [(proc, log) for proc, log in workers if log not in ran_job]
    assert computed(other[1]) == by_pid[other[0].pid]  # the other worker's share ran as Celery window tasks
    # every task is accounted for once: computed by the other worker, or skipped (the job had claimed it)
    wait_for(lambda: sum(computed(log) + skipped(log) for _, log in workers) == 9)


def test_one_worker_of_concurrency_one_computes_every_window_in_the_job_and_finishes(stack, single):  # noqa: F811
    """The job holds the only worker slot, so no window task can run while it waits: it computes them all."""
    stack.extra_env = dict(ORTHO_ENV) | {"GROUNDRISK_WORKER_CONCURRENCY": "1"}
    proc, log = stack.worker()
    item, job = run_on_stack(stack, single[0])
    assert_same_run(single, stack, item, job)
    assert pids(job["result"]["workers"]) == {proc.pid: 9}
    assert wait_for(lambda: skipped(log) == 9)  # the tasks, taken once the job ended, found their run gone
    assert computed(log) == 0


def test_a_cancel_stops_a_fanned_out_job_at_a_window_and_keeps_nothing(stack, tmp_path):  # noqa: F811
    stack.extra_env = dict(ORTHO_ENV)
    _, log = stack.worker()
    stack.worker()
    stack.serve()
    tif = write_ortho(tmp_path / "big.tif", 2048, 1536)  # 8 x 6 windows of 256 px
    with stack.client() as c:
        item = upload_ortho(c, tif)
        job_id = item["prediction"]["job"]["id"]
        wait_for(lambda: (c.get(f"/api/jobs/{job_id}").json()["stage"] or "").startswith("window "), 60)
        assert c.post(f"/api/jobs/{job_id}/cancel").status_code == 200
        job = wait_for(lambda: (j := c.get(f"/api/jobs/{job_id}").json())["status"] not in ("running", "cancelling")
                       and j, 60)
    assert job["status"] == "cancelled" and job["stage"].startswith("cancelled after window "), job
    assert int(job["stage"].split()[3]) < 48
    storage = Storage(stack.settings.files_dir)
    assert not list(storage.root.joinpath("ortho").rglob(f"{item['sha256']}_*-*")), "no layer COG is kept"
    assert not list(stack.settings.temp_dir.glob("ortho-*")), "the run's folder (and its windows') is removed"
