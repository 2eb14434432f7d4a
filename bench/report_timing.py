"""How long a flight's evidence report takes: the first HTML report (every image's maps, zones and overlays are
computed) and the second (cached), and the per-media progress steps the first one reported (issue 38).

In-process (the app on a fresh data dir, FastAPI's TestClient, an analyst with a token made through the
accounts service): uploads ``--images`` SDD images of ``--data``, waits for their predictions, then times
GET /api/flights/{id}/report.html twice, the first with ``progress=TOKEN`` (GET /api/report-progress/TOKEN
afterwards says what it counted). Prints JSON (``--json OUT`` to keep it).

    .venv/bin/python bench/report_timing.py [--data ../shared/data/sdd] [--images 6] [--model M.onnx]
                                            [--json docs/bench/report_timing.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastapi.testclient import TestClient  # noqa: E402

from app.config import Settings  # noqa: E402
from app.db import make_engine, make_session_factory, upgrade  # noqa: E402
from app.main import create_app  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.services import accounts  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402


def _token(settings: Settings) -> str:
    upgrade(settings.database_url, files_dir=settings.files_dir)
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            user = accounts.create_user(session, username="bench", role="analyst", password="bench-password-123")
            return accounts.create_token(session, user=user, name="bench")
    finally:
        engine.dispose()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "sdd"))
    ap.add_argument("--images", type=int, default=6)
    ap.add_argument("--model", help="ONNX model (default: the shipped one)")
    ap.add_argument("--json")
    args = ap.parse_args(argv)

    data = Path(tempfile.mkdtemp(prefix="groundrisk-report-timing-"))
    model = {"model": Path(args.model)} if args.model else {}
    settings = Settings.from_env(env={}, data_dir=data, threads=1, **model)
    headers = {"Authorization": f"Bearer {_token(settings)}"}
    files = sorted((Path(args.data) / "images").glob("*.jpg"))[: args.images]
    with TestClient(create_app(settings)) as c:
        flight = c.post("/api/flights", json={"name": "report timing"}, headers=headers).json()["id"]
        up = c.post(f"/api/flights/{flight}/media", headers=headers,
                    files=[("files", (p.name, p.read_bytes(), "image/jpeg")) for p in files]).json()
        deadline = time.monotonic() + 1800
        for item in up:
            while (job := c.get(f"/api/jobs/{item['prediction']['job']['id']}", headers=headers).json())[
                    "status"] not in ("done", "failed"):
                if time.monotonic() > deadline:
                    raise SystemExit(f"prediction did not finish: {job}")
                time.sleep(0.2)
        times = []
        for query in ("?progress=bench-first-report", ""):
            t0 = time.perf_counter()
            r = c.get(f"/api/flights/{flight}/report.html{query}", headers=headers)
            times.append(round(time.perf_counter() - t0, 2))
            r.raise_for_status()
        progress = c.get("/api/report-progress/bench-first-report", headers=headers).json()
    result = {"images": len(files), "size": "SDD as stored", "first_report_s": times[0], "second_report_s": times[1],
              "per_image_first_s": round(times[0] / max(1, len(files)), 2), "progress": progress,
              "html_bytes": len(r.content), "cpu": cpu_info()}
    print(json.dumps(result, indent=1))
    save(result, args.json, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
