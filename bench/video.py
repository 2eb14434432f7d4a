"""End-to-end video throughput: decode + segment + risk + memory + annotate + encode, in frames/s.

    python bench/video.py [--model FILE.onnx] [--video FILE] [--rate 2] [--every-frame] [--window 6] [--json OUT]

Defaults: the shipped model (``app.ml.shipped.resolve_model``) and ``../shared/data/video/nadir_junction.mp4``.
Not a test: prints one line per setting and a JSON summary.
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

from app.ml.segmenter import Segmenter  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.risk.tables import default_table  # noqa: E402
from app.video.memory import RiskMemory  # noqa: E402
from app.video.pipeline import DEFAULT_WINDOW, process_video  # noqa: E402
from app.video.probe import probe_video  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402

SAMPLE = ROOT.parent / "shared" / "data" / "video" / "nadir_junction.mp4"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="ONNX model (default: the shipped model)")
    ap.add_argument("--video", default=str(SAMPLE))
    ap.add_argument("--rate", type=float, default=2.0, help="sampled frames per second of video")
    ap.add_argument("--every-frame", action="store_true")
    ap.add_argument("--window", type=int, default=DEFAULT_WINDOW, help="memory window (0: no memory)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--policy", default="downscale", choices=["downscale", "tile"])
    ap.add_argument("--json", help="also write the summary here")
    args = ap.parse_args(argv)

    model = resolve_model(args.model)
    seg = Segmenter.from_path(model, threads=args.threads, policy=args.policy)
    info = probe_video(args.video)
    rate = None if args.every_frame else args.rate
    stages: dict[str, float] = {}

    def on_frame(done, total, fr):
        for k, v in fr.timings_ms.items():
            stages[k] = stages.get(k, 0.0) + v

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = process_video(args.video, seg, default_table(), tmp, rate_fps=rate, on_frame=on_frame,
                                memory=RiskMemory(args.window) if args.window > 0 else None)
        wall = time.perf_counter() - t0
        size = (Path(tmp) / "annotated.mp4").stat().st_size
    n = summary["done"]
    result = {
        "model": model.name, "video": Path(args.video).name, "size": f"{info.width}x{info.height}",
        "source_fps": info.fps, "rate_fps": rate, "frames": n, "wall_s": round(wall, 2),
        "frames_per_s": round(n / wall, 3), "video_s_per_wall_s": round(info.duration_s / wall, 3),
        "mean_stage_ms": {k: round(v / n, 1) for k, v in stages.items()}, "annotated_mp4_bytes": size,
    }
    print(f"{result['frames']} frames of {result['size']} in {wall:.2f} s: {result['frames_per_s']:.2f} frames/s "
          f"end to end ({model.name}, rate {rate or 'every frame'})")
    print(json.dumps(result, indent=1))
    save(result, args.json, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
