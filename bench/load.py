"""Load test on loopback: read latency (p50/p95) under concurrent clients while inference runs.

Starts a real ``groundrisk serve`` on a free loopback port with a fresh data dir, creates an analyst
and a token, uploads images (queuing inference jobs), then runs ``--clients`` threads that each make
``--requests`` reads (flight list, media JSON, gallery page, risk layer PNG) while the jobs run, and one
thread that keeps uploading. Bounded in count and time; prints JSON (``--json OUT`` to keep it).

    .venv/bin/python bench/load.py [--images DIR] [--clients 20] [--requests 30] [--model M.onnx]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.outputs import command_line, save  # noqa: E402

CLI = [sys.executable, "-m", "app.cli"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _synthetic_jpeg(seed: int) -> bytes:
    from PIL import Image

    rng = np.random.default_rng(seed)
    img = np.kron(rng.integers(0, 255, (100, 150, 3), dtype=np.uint8), np.ones((10, 10, 1), np.uint8))
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, "JPEG", quality=85)
    return buf.getvalue()


def _percentiles(xs: list[float]) -> dict:
    a = np.sort(np.asarray(xs)) * 1e3
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p95_ms": float(np.percentile(a, 95)),
            "max_ms": float(a.max())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", help="folder of JPEGs to upload (default: synthetic 1500x1000 images)")
    ap.add_argument("--uploads", type=int, default=6, help="images queued for inference before the load")
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--requests", type=int, default=30, help="reads per client")
    ap.add_argument("--model")
    ap.add_argument("--json")
    args = ap.parse_args(argv)

    data = Path(tempfile.mkdtemp(prefix="groundrisk-load-"))
    env = {**os.environ, "GROUNDRISK_DATA_DIR": str(data), "GROUNDRISK_INFERENCE_RATE_PER_MINUTE": "100000",
           "GROUNDRISK_INFERENCE_BURST": "100000"}
    if args.model:
        env["GROUNDRISK_MODEL"] = args.model
    subprocess.run([*CLI, "db", "upgrade"], env=env, cwd=ROOT, check=True, capture_output=True)
    subprocess.run([*CLI, "user", "create", "bench", "--role", "analyst"], input="bench-password-123\n", text=True,
                   env=env, cwd=ROOT, check=True, capture_output=True)
    token = subprocess.run([*CLI, "token", "create", "bench"], env=env, cwd=ROOT, check=True, capture_output=True,
                           text=True).stdout.strip().split()[-1]
    port = _free_port()
    server = subprocess.Popen([*CLI, "serve", "--port", str(port)], env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    headers = {"Authorization": f"Bearer {token}"}
    try:
        with httpx.Client(base_url=base, headers=headers, timeout=60) as c:
            for _ in range(100):
                try:
                    if c.get("/healthz").status_code == 200:
                        break
                except httpx.TransportError:
                    time.sleep(0.2)
            flight = c.post("/api/flights", json={"name": "load test"}).json()["id"]
            files = sorted(Path(args.images).glob("*.jpg"))[: args.uploads] if args.images else []
            blobs = [p.read_bytes() for p in files] or [_synthetic_jpeg(i) for i in range(args.uploads)]
            up = c.post(f"/api/flights/{flight}/media",
                        files=[("files", (f"img{i}.jpg", b, "image/jpeg")) for i, b in enumerate(blobs)])
            media = [m["id"] for m in up.json() if "id" in m]
            first_done = time.perf_counter()
            deadline = time.monotonic() + 300
            while (pred := c.get(f"/api/media/{media[0]}").json()["prediction"])["status"] != "done":
                if pred["status"] == "failed" or time.monotonic() > deadline:
                    raise SystemExit(f"first prediction did not finish: {pred}")
                time.sleep(0.2)
            first_done = time.perf_counter() - first_done
            pending = [c.get(f"/api/media/{m}").json()["prediction"]["status"] for m in media]

        lat: dict[str, list[float]] = {"api": [], "page": [], "layer": [], "upload": []}
        errors: list[str] = []
        stop = threading.Event()
        lock = threading.Lock()

        def reader(i: int) -> None:
            paths = [("api", "/api/flights"), ("api", f"/api/media/{media[i % len(media)]}"),
                     ("page", f"/flights/{flight}"), ("layer", f"/api/media/{media[0]}/layers/risk.png")]
            with httpx.Client(base_url=base, headers=headers, timeout=60) as c:
                for k in range(args.requests):
                    kind, path = paths[(i + k) % len(paths)]
                    t0 = time.perf_counter()
                    r = c.get(path)
                    dt = time.perf_counter() - t0
                    with lock:
                        lat[kind].append(dt)
                        if r.status_code >= 400:
                            errors.append(f"{path}: {r.status_code}")

        def uploader() -> None:
            with httpx.Client(base_url=base, headers=headers, timeout=60) as c:
                n = 0
                while not stop.is_set() and n < 10:
                    t0 = time.perf_counter()
                    c.post(f"/api/flights/{flight}/media", files=[("files", (f"extra{n}.jpg", blobs[0], "image/jpeg"))])
                    with lock:
                        lat["upload"].append(time.perf_counter() - t0)
                    n += 1

        threads = [threading.Thread(target=reader, args=(i,)) for i in range(args.clients)]
        up_thread = threading.Thread(target=uploader)
        t0 = time.perf_counter()
        up_thread.start()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        stop.set()
        up_thread.join()
        wall = time.perf_counter() - t0
        with httpx.Client(base_url=base, headers=headers, timeout=60) as c:
            statuses = [c.get(f"/api/media/{m}").json()["prediction"]["status"] for m in media]
    finally:
        server.terminate()
        server.wait(10)
    out = {"clients": args.clients, "requests_per_client": args.requests, "wall_s": wall,
           "first_prediction_s": first_done,
           "jobs_pending_at_start": sum(s in ("queued", "running") for s in pending),
           "statuses_after": statuses, "errors": errors[:10],
           **{k: _percentiles(v) for k, v in lat.items() if v}}
    print(json.dumps(out, indent=1))
    save(out, args.json, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
