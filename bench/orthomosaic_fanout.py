"""Celery fan-out of an orthomosaic's windows: ``groundrisk predict ORTHO.tif`` in one process against the same
run with ``GROUNDRISK_QUEUE=celery`` and ``--workers`` real ``groundrisk worker`` processes on this machine.

A mosaic of SDD val images (``--size`` megapixels, as bench/orthomosaic.py writes it) is predicted in windows of
``--window-px``, ``--rounds`` times each way, interleaved (one process, then fanned out, then again), each run a
``groundrisk predict`` process of its own; a redis-server on a free loopback port is the broker, the workers run
on a migrated SQLite data dir with ``GROUNDRISK_THREADS=--threads`` each (the single process has the same
threads). Per run: wall seconds; per fanned-out run, how many windows each worker took; and whether every
output COG has the single process's pixels. The load average before each run is kept (the machine may be
shared).

    .venv/bin/python bench/orthomosaic_fanout.py [--size 6] [--workers 2] [--threads 1] [--window-px 1024]
                                                 [--rounds 2] [--json docs/bench/orthomosaic_fanout.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.ml.cpu import cpu_info  # noqa: E402
from bench.orthomosaic import GRIDS, TILE_H, TILE_W, write_mosaic  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402

BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_redis() -> tuple[subprocess.Popen, str]:
    import redis

    port = free_port()
    proc = subprocess.Popen([shutil.which("redis-server") or "redis-server", "--port", str(port), "--bind",
                             "127.0.0.1", "--save", "", "--appendonly", "no"], stdout=subprocess.DEVNULL)
    url = f"redis://127.0.0.1:{port}/0"
    for _ in range(200):
        try:
            redis.Redis.from_url(url).ping()
            return proc, url
        except redis.ConnectionError:
            time.sleep(0.05)
    raise RuntimeError("redis-server did not start")


def start_workers(n: int, env: dict, logs: Path) -> list[subprocess.Popen]:
    """``n`` workers on a migrated data dir, once each says it is ready."""
    subprocess.run([BIN / "groundrisk", "db", "upgrade"], env=env, check=True, capture_output=True)
    procs, paths = [], []
    for i in range(n):
        paths.append(logs / f"worker-{i + 1}.log")
        with paths[-1].open("wb") as out:
            procs.append(subprocess.Popen([BIN / "groundrisk", "worker"], env=env, stdout=out,
                                          stderr=subprocess.STDOUT))
    deadline = time.monotonic() + 180
    while not all(" ready." in p.read_text() for p in paths):
        if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
            raise RuntimeError("a worker did not start: " + paths[0].read_text()[-2000:])
        time.sleep(0.2)
    return procs


def predict(tif: Path, out: Path, args, env: dict) -> dict:
    out.mkdir()
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    subprocess.run([BIN / "groundrisk", "predict", str(tif), "--out", str(out), "--threads", str(args.threads),
                    "--window-px", str(args.window_px)], env=env, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    info = json.loads((out / f"{tif.stem}.json").read_text())
    return {"wall_s": round(wall, 2), "load_before": round(load, 2), "workers": info["workers"],
            "windows": info["windows"]}


def same_pixels(a: Path, b: Path, stem: str) -> bool:
    import numpy as np
    import rasterio

    for name in ("class", "risk", "confidence"):
        with rasterio.open(a / f"{stem}.{name}.tif") as x, rasterio.open(b / f"{stem}.{name}.tif") as y:
            if not np.array_equal(x.read(1), y.read(1)):
                return False
    return True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=6, choices=sorted(GRIDS))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--window-px", type=int, default=1024)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--model")
    p.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "sdd"))
    p.add_argument("--gsd-cm", type=float, default=1.79)
    p.add_argument("--json")
    args = p.parse_args(argv)
    from app.ml.shipped import resolve_model

    model = str(resolve_model(args.model))
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        cols, rows = GRIDS[args.size]
        tif = tmp / f"mosaic{args.size}.tif"
        write_mosaic(tif, Path(args.data), cols, rows, args.gsd_cm / 100)
        redis_proc, broker = start_redis()
        base = {k: v for k, v in os.environ.items() if not k.startswith("GROUNDRISK_")} | {
            "GROUNDRISK_MODEL": model, "GROUNDRISK_THREADS": str(args.threads),
            "GROUNDRISK_DATA_DIR": str(tmp / "data"), "GROUNDRISK_BROKER_URL": broker}
        fanned = base | {"GROUNDRISK_QUEUE": "celery"}
        workers: list[subprocess.Popen] = []
        try:
            workers = start_workers(args.workers, fanned, tmp)
            runs: dict[str, list[dict]] = {"one process": [], "fanned out": []}
            for r in range(args.rounds):
                runs["one process"].append(predict(tif, tmp / f"one-{r}", args, base))
                runs["fanned out"].append(predict(tif, tmp / f"fan-{r}", args, fanned))
                runs["fanned out"][-1]["same_pixels"] = same_pixels(tmp / f"one-{r}", tmp / f"fan-{r}", tif.stem)
        finally:
            for proc in [*workers, redis_proc]:
                proc.terminate()
            for proc in [*workers, redis_proc]:
                proc.wait(60)
    best = {k: min(r["wall_s"] for r in v) for k, v in runs.items()}
    result = {"cpu": cpu_info(), "size": {"megapixels": cols * TILE_W * rows * TILE_H / 1e6,
                                          "width": cols * TILE_W, "height": rows * TILE_H},
              "model": Path(model).name, "workers": args.workers, "threads": args.threads,
              "window_px": args.window_px, "runs": runs, "best_wall_s": best,
              "speedup": round(best["one process"] / best["fanned out"], 2)}
    print(json.dumps(result, indent=1))
    save(result, args.json, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
