"""A measurement, not a test (not collected: run it by path with ``-s``): the server process's peak RSS growth over
the upload and the ortho job of a PROBE_W x PROBE_H GeoTIFF (default 12000 x 8000), printed as one ``PROBE`` JSON
line; ``PROBE_NOMODEL=1``: the upload alone (the job fails at once without a model). docs/geo.md quotes it::

    OMP_NUM_THREADS=1 [PROBE_NOMODEL=1] [PROBE_W=6000 PROBE_H=4000] pytest -q -s tests/web/probe_ortho_memory.py
"""
import json
import os
import subprocess
import sys
import time

import httpx

from tests.web.conftest import LiveServer, bearer, make_settings, wait_job
from tests.web.test_body_limits import RssPeak, rss_mb

SIDE_W, SIDE_H = int(os.environ.get("PROBE_W", 12000)), int(os.environ.get("PROBE_H", 8000))


def test_ortho_memory_probe(tmp_path, template_db, tiny_model):
    tif = tmp_path / "big.tif"
    subprocess.run([sys.executable, "-c", f"""
import sys; sys.path.insert(0, '.')
from tests.geo.test_geo_orthomosaic import write_ortho
from pathlib import Path
write_ortho(Path('{tif}'), {SIDE_W}, {SIDE_H})
"""], check=True)
    model = tmp_path / "absent.onnx" if os.environ.get("PROBE_NOMODEL") else tiny_model
    settings = make_settings(tmp_path / "data", template_db, model)
    out = {"pixels": SIDE_W * SIDE_H, "file_mb": tif.stat().st_size / 1e6}
    with LiveServer(settings) as server, httpx.Client(base_url=server.url, timeout=600,
                                                      headers=bearer("analyst")) as c:
        flight = c.post("/api/flights", json={"name": "big"}).json()["id"]
        with RssPeak() as up:
            t0 = time.perf_counter()
            with tif.open("rb") as f:
                r = c.post(f"/api/flights/{flight}/media", files=[("files", ("big.tif", f, "image/tiff"))])
            out["upload_s"] = time.perf_counter() - t0
            (item,) = r.json()
            with RssPeak() as job:
                t1 = time.perf_counter()
                done = wait_job(c.get, item["prediction"]["job"]["id"], timeout=1800)
                out["job_s"] = time.perf_counter() - t1
        out |= {"upload_peak_mb": up.peak, "job_peak_mb": job.peak, "base_mb": up.base, "status": done["status"],
                "windows": (done.get("result") or {}).get("windows"), "error": done.get("error")}
        out["end_rss_mb"] = rss_mb()
    print("PROBE", json.dumps(out))
