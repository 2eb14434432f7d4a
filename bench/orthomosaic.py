"""Orthomosaic speed and memory: ``groundrisk predict ORTHO.tif`` end to end on mosaics of val images.

A k x l grid of SDD val images (1500 x 1000 each) is written as a tiled RGB GeoTIFF (block by block; UTM 32N,
north up) at ``--gsd-cm`` (default 1.79 cm/px, the median native SDD GSD of the shipped model card) for each
``--sizes`` megapixel count (6: 2x2, 24: 4x4, 96: 8x8 images). Each runs in its own process through
:func:`app.geo.orthomosaic.predict_orthomosaic` (windows, scale-aware tiles, risk, zones, three COGs, GeoJSON);
per size: seconds, seconds per megapixel, the network's own time (the backend's ``run`` calls, timed around
each) and its share of the total, the COG translation's time, and the process's peak RSS. The same in CPU seconds
of the process (``cpu_s``, ``network_cpu_s``, ``cpu_pipeline_over_network``): on a machine shared with other jobs a
process waits for a core for part of its wall time, in the network and around it alike, and its CPU time leaves
that wait out.

``--seams W`` also runs the first size in windows of ``W`` px and in one window and gives the share of class and
risk pixels on which they agree (what the window seams change).

``--profile`` runs each size under cProfile on the process's CPU clock and adds ``stages``: the CPU seconds spent in
each stage of the pipeline (:data:`STAGES`: the cumulative time of the functions that do it, the network's from the
stopwatch), ``other`` what none of them holds, and the ten functions of most own time (cProfile's overhead
included: read the shares).

    .venv/bin/python bench/orthomosaic.py [--sizes 6 24 96] [--model M.onnx] [--threads 2] [--window-px 2048]
                                          [--seams 1024] [--profile] [--json docs/bench/orthomosaic.json]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import math
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.ml.cpu import cpu_info  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402

TILE_W, TILE_H = 1500, 1000
GRIDS = {6: (2, 2), 24: (4, 4), 96: (8, 8)}
STAGES = {
    "read windows": [("app/geo/orthomosaic.py", "_rgb")],
    "tiling and blending logits": [("app/ml/segmenter.py", "logits")],  # less the network's time
    "upsample + softmax + argmax": [("app/ml/segmenter.py", "upsample_argmax"), ("app/ml/segmenter.py", "softmax")],
    "domain check": [("app/ml/domain.py", "check_domain")],
    "tail probabilities": [("app/risk/decision.py", "tail_probabilities")],
    "table lookup": [("app/risk/maps.py", "risk_map")],
    "decision rule planes": [("app/risk/decision.py", "decide")],
    "safety buffers": [("app/risk/maps.py", "buffer_levels")],
    "argmax level shares": [("app/risk/maps.py", "level_shares")],
    "zone search": [("app/risk/zones.py", "find_zones")],
    "probable objects": [("app/geo/objects.py", "probable_objects")],
    "people": [("app/geo/orthomosaic.py", "_core_people")],
    "COG window writes": [("app/geo/raster.py", "write")],
    "COG finish (overviews, layout)": [("app/geo/raster.py", "finish")],
    "GeoJSON + JSON": [("app/geo/features.py", "geojson_bytes"), ("app/prediction.py", "_write")],
}
"""Stage -> the (file, function) pairs whose cumulative time it is (none of them calls another of another stage)."""


def write_mosaic(path: Path, data: Path, cols: int, rows: int, gsd_m: float) -> None:
    """``cols`` x ``rows`` val images as a tiled GeoTIFF, one image (one window) in memory at a time."""
    import rasterio
    from rasterio.transform import from_origin
    from rasterio.windows import Window

    from app.imaging import read_image
    from app.ml.processing import resize_image

    stems = [s.strip() for s in (data / "val.txt").read_text().split() if s.strip()]
    with rasterio.open(path, "w", driver="GTiff", width=cols * TILE_W, height=rows * TILE_H, count=3, dtype="uint8",
                       crs="EPSG:32632", transform=from_origin(465_000.0, 5_250_000.0, gsd_m, gsd_m), tiled=True,
                       blockxsize=512, blockysize=512, compress="deflate", BIGTIFF="IF_SAFER") as dst:
        for r in range(rows):
            for c in range(cols):
                stem = stems[(r * cols + c) % len(stems)]
                rgb = resize_image(read_image(next((data / "images").glob(f"{stem}.*"))), TILE_W, TILE_H)
                dst.write(rgb.transpose(2, 0, 1), window=Window(c * TILE_W, r * TILE_H, TILE_W, TILE_H))


def _predict(path: Path, out: Path, segmenter, window: int) -> dict:
    from app.geo.orthomosaic import predict_orthomosaic
    from app.risk.buffers import DEFAULT
    from app.risk.decision import default_rule
    from app.risk.tables import default_table
    from app.risk.zone_params import ZoneParams

    return predict_orthomosaic(path, out, path.stem, segmenter, default_table(), default_rule(), DEFAULT,
                               ZoneParams(radius_m=2.5), window=window)


def _segmenter(model: str | None, threads: int):
    from app.ml.segmenter import Segmenter
    from app.ml.shipped import resolve_model

    return Segmenter.from_path(resolve_model(model), threads=threads)


def seams(path: Path, tmp: Path, model: str | None, threads: int, window: int) -> dict:
    """Class and risk agreement between windows of ``window`` px and one window over the whole raster."""
    import rasterio

    segmenter, maps = _segmenter(model, threads), {}
    for name, size in (("windows", window), ("one", 1 << 16)):
        out = tmp / f"seams-{name}"
        out.mkdir()
        info = _predict(path, out, segmenter, size)
        with rasterio.open(out / f"{path.stem}.class.tif") as c, rasterio.open(out / f"{path.stem}.risk.tif") as r:
            maps[name] = (c.read(1), r.read(1), info["windows"])
    (c1, r1, n), (c2, r2, _) = maps["windows"], maps["one"]
    return {"window_px": window, "windows": n, "class_agreement": float((c1 == c2).mean()),
            "risk_agreement": float((r1 == r2).mean())}


def _stages(stats, total_s: float, network_s: float) -> dict:
    """CPU seconds per :data:`STAGES` entry from a run's ``pstats.Stats`` (the network from the stopwatch)."""
    cum: dict[str, float] = {}
    for (file, _, name), (*_, inclusive, _) in stats.stats.items():
        for stage, where in STAGES.items():
            if any(file.endswith(f) and name == n for f, n in where):
                cum[stage] = cum.get(stage, 0.0) + inclusive
    stages = {"network": network_s} | {k: cum.get(k, 0.0) for k in STAGES}
    stages["tiling and blending logits"] -= network_s
    stages["other"] = total_s - sum(stages.values())
    return {k: round(v, 4) for k, v in stages.items()}


def _top(stats, n: int = 10) -> list[dict]:
    """The ``n`` functions of most own time in a run's ``pstats.Stats``."""
    rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:n]
    return [{"function": f"{Path(file).name}:{line}({name})", "calls": nc, "own_s": round(own, 4),
             "cumulative_s": round(inclusive, 4)} for (file, line, name), (_, nc, own, inclusive, _) in rows]


def run_one(path: Path, out: Path, model: str | None, threads: int, window: int, profile: bool = False) -> dict:
    """One orthomosaic through the pipeline in this process; the network's time is summed around each call
    (the modules are imported before the clock starts: their import is no part of a run)."""
    import app.geo.orthomosaic  # noqa: F401

    segmenter = _segmenter(model, threads)
    network = {"s": 0.0, "cpu_s": 0.0, "calls": 0}
    run = segmenter.backend.run

    def timed(x):
        t, c = time.perf_counter(), time.process_time()
        try:
            return run(x)
        finally:
            network["s"] += time.perf_counter() - t
            network["cpu_s"] += time.process_time() - c
            network["calls"] += 1

    segmenter.backend.run = timed  # the bench's stopwatch around the network, nothing else changes
    profiler = cProfile.Profile(time.process_time) if profile else None  # CPU seconds, as cpu_s
    t0, c0 = time.perf_counter(), time.process_time()
    if profiler:
        profiler.enable()
    info = _predict(path, out, segmenter, window)
    if profiler:
        profiler.disable()
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    got = {"total_s": total, "network_s": network["s"], "network_calls": network["calls"], "cpu_s": cpu,
           "network_cpu_s": network["cpu_s"], "cpu_pipeline_over_network": cpu / network["cpu_s"] - 1,
           "cog_s": info["timings_ms"]["cog"] / 1e3, "windows": info["windows"], "scale": info["scale"]["summary"],
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if profiler:
        stats = pstats.Stats(profiler)
        got |= {"stages": _stages(stats, cpu, network["cpu_s"]), "top": _top(stats)}
    return got


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[6, 24, 96], choices=sorted(GRIDS))
    p.add_argument("--model")
    p.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "sdd"))
    p.add_argument("--gsd-cm", type=float, default=1.79)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--window-px", type=int, default=2048)
    p.add_argument("--seams", type=int, metavar="W", help="also compare windows of W px with one window")
    p.add_argument("--profile", action="store_true", help="run under cProfile: seconds per stage")
    p.add_argument("--json")
    p.add_argument("--one", nargs=2, metavar=("TIF", "OUT"), help=argparse.SUPPRESS)  # the child process
    args = p.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(Path(args.one[0]), Path(args.one[1]), args.model, args.threads, args.window_px,
                                 args.profile)))
        return 0
    rows, seam = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            cols, nrows = GRIDS[size]
            tif = Path(tmp) / f"mosaic{size}.tif"
            write_mosaic(tif, Path(args.data), cols, nrows, args.gsd_cm / 100)
            child = [sys.executable, __file__, "--one", str(tif), tmp, "--threads", str(args.threads),
                     "--window-px", str(args.window_px), *(["--model", args.model] if args.model else []),
                     *(["--profile"] if args.profile else [])]
            got = json.loads(subprocess.run(child, capture_output=True, text=True, check=True).stdout)
            mp = cols * TILE_W * nrows * TILE_H / 1e6
            row = {"megapixels": mp, "width": cols * TILE_W, "height": nrows * TILE_H, **got,
                   "s_per_mp": got["total_s"] / mp, "network_share": got["network_s"] / got["total_s"],
                   "pipeline_over_network": got["total_s"] / got["network_s"] - 1 if got["network_s"] else math.nan}
            rows.append(row)
            if args.seams and seam is None:
                seam = seams(tif, Path(tmp), args.model, args.threads, args.seams) | {"megapixels": mp}
                print(f"seams: {seam['windows']} windows of {args.seams} px vs one window: class pixels agree "
                      f"{100 * seam['class_agreement']:.1f} %, risk {100 * seam['risk_agreement']:.1f} %", flush=True)
            print(f"{mp:5.0f} MP {row['width']}x{row['height']}: {got['total_s']:7.1f} s, {row['s_per_mp']:.2f} s/MP, "
                  f"network {got['network_s']:.1f} s ({100 * row['network_share']:.0f} %), COG {got['cog_s']:.1f} s, "
                  f"peak RSS {got['peak_rss_mb']:.0f} MB; CPU {got['cpu_s']:.1f} s, network "
                  f"{got['network_cpu_s']:.1f} s: the pipeline adds {got['cpu_pipeline_over_network']:.2f} x it",
                  flush=True)
            for stage, sec in got.get("stages", {}).items():
                print(f"      {stage:32s} {sec:6.2f} s CPU  {100 * sec / got['cpu_s']:4.1f} %", flush=True)
            for f in Path(tmp).glob(f"mosaic{size}*"):
                f.unlink()
    save({"cpu": cpu_info(), "gsd_cm": args.gsd_cm, "window_px": args.window_px, "threads": args.threads,
          "rows": rows, "seams": seam}, args.json, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
