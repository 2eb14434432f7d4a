"""A model over image files, no database: ``predict`` (maps and landing zones) and ``evaluate`` (metrics against
id labels).

A bad input file prints one progress line naming it, the other files are still processed, and the exit code
is 2.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from app.cli.common import EXIT_INPUT_ERROR, CommandError, CommandGroup, opt, progress, read_json
from app.ml.scale_policy import DEFAULT_MAX_TILES
from app.ml.views import VIEW_NAMES

DEFAULT_ZONE_RADIUS_PX = 16.0

commands = CommandGroup()


def model_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", help="ONNX model file (default: $GROUNDRISK_MODEL, else the shipped model)")
    p.add_argument("--risk-table", help="class-to-risk table JSON (default: the paper's)")
    p.add_argument("--rule", help="decision rule JSON, or 'argmax' (default: the shipped conservative rule, "
                                  "app/risk/data/decision_rule.json)")
    p.add_argument("--threads", type=int, help="inference threads (default: all cores, at most 8)")
    p.add_argument("--backend", choices=("onnxruntime", "torch"), default="onnxruntime")
    p.add_argument("--policy", choices=("auto", "downscale", "tile"), default="auto",
                   help="auto (default): with a ground scale, objects at training scale (tiled when needed), else "
                        "downscale; downscale: fit into the model's working size; tile: overlapping tiles at "
                        "--tile-scale")
    p.add_argument("--tile-scale", type=float, default=1.0, help="with --policy tile: resize factor before tiling")
    p.add_argument("--views", choices=VIEW_NAMES, default="none",
                   help="test-time views per network input: none (default), flips (4 passes) or d8 (8: flips and "
                        "transposes); their logits are averaged")
    p.add_argument("--max-tiles", type=int, default=DEFAULT_MAX_TILES,
                   help=f"with --policy auto: most tiles per image (default {DEFAULT_MAX_TILES})")


def zone_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("landing zones")
    g.add_argument("--zone-level", type=int, default=2, metavar="K",
                   help="zones hold no pixel of level >= K (default 2: only levels 0 and 1)")
    size = g.add_mutually_exclusive_group()
    size.add_argument("--zone-radius-px", type=float, metavar="R",
                      help=f"zone radius in pixels (default {DEFAULT_ZONE_RADIUS_PX:g})")
    size.add_argument("--zone-radius-m", type=float, metavar="M",
                      help="zone radius in metres on the ground (needs a ground scale: EXIF or the flags below)")
    g.add_argument("--zone-top", type=int, default=5, metavar="N", help="at most N zones per image (default 5)")
    g.add_argument("--gsd-cm", type=float, help="ground sampling distance of the images (cm per pixel); "
                   "overrides altitude and camera")
    g.add_argument("--altitude-m", type=float, help="height above ground (m); overrides EXIF GPS altitude")
    g.add_argument("--focal-mm", type=float, help="lens focal length (mm); overrides EXIF")
    g.add_argument("--sensor-width-mm", type=float, help="sensor width (mm, long side)")


def _segmenter(args):
    from app.config import Settings
    from app.ml.scale_policy import Budget
    from app.ml.segmenter import Segmenter
    from app.ml.shipped import resolve_model

    settings = Settings.from_env(model=args.model, threads=args.threads)  # the flags, else GROUNDRISK_MODEL/THREADS
    return Segmenter.from_path(resolve_model(settings.model), threads=settings.threads, backend=args.backend,
                               policy=args.policy, tile_scale=args.tile_scale, budget=Budget(max_tiles=args.max_tiles),
                               views=args.views)


def _rule(args):
    from app.risk.decision import ARGMAX, default_rule, parse_rule

    if args.rule == "argmax":
        return ARGMAX
    return parse_rule(read_json(args.rule)) if args.rule else default_rule()


def _table(args):
    from app.risk.tables import default_table, load_table

    return load_table(args.risk_table) if args.risk_table else default_table()


def _zone_params(args):
    """ZoneParams from the --zone-* flags (radius in metres needs a ground scale, else pixels are used)."""
    from app.risk.zone_params import ZoneParams

    radius_px = args.zone_radius_px
    if radius_px is None and args.zone_radius_m is None:
        radius_px = DEFAULT_ZONE_RADIUS_PX
    try:
        return ZoneParams(max_level=args.zone_level, radius_px=radius_px, radius_m=args.zone_radius_m,
                          top_n=args.zone_top)
    except ValueError as exc:
        raise CommandError(f"landing zones: {exc}") from exc


def _scale_for(args, path: Path, width: int, height: int):
    """Ground scale of one image: --gsd-cm, else --altitude-m/--focal-mm/--sensor-width-mm over the file's EXIF."""
    from app.imaging import read_exif
    from app.risk.scale import scale_from_metadata

    try:
        exif = read_exif(path.read_bytes())
    except OSError:
        exif = {}
    manual = {"altitude_agl_m": args.altitude_m, "focal_length_mm": args.focal_mm,
              "sensor_width_mm": args.sensor_width_mm,
              "metres_per_pixel": args.gsd_cm / 100 if args.gsd_cm is not None else None}
    return scale_from_metadata(exif, {k: v for k, v in manual.items() if v is not None},
                               image_width_px=width, image_height_px=height)


def _orthomosaic(path: Path) -> bool:
    """Whether ``path`` is a georeferenced GeoTIFF (run window by window, :mod:`app.geo.orthomosaic`)."""
    if path.suffix.lower() not in (".tif", ".tiff"):
        return False
    from app.geo.raster import is_georeferenced

    return is_georeferenced(path)


def _predict_orthomosaic(args, path: Path, out: Path, stem: str, run: tuple, position: tuple[int, int]) -> int:
    """One orthomosaic through :func:`app.geo.orthomosaic.predict_orthomosaic` (with GROUNDRISK_QUEUE=celery, its
    windows on the Celery workers: app/jobs/orthomosaic_tasks.py); 1 when it failed, else 0."""
    from app.config import Settings
    from app.geo.orthomosaic import predict_orthomosaic, recipe
    from app.geo.raster import RasterError
    from app.jobs.orthomosaic_tasks import FanOutError, fan_out

    if args.window_px < 256:
        raise CommandError(f"--window-px must be at least 256, got {args.window_px}")
    settings = Settings.from_env()
    app = None
    try:
        if settings.queue == "celery":
            from app.jobs.celery_tasks import celery_app

            app = celery_app(settings.broker_url)
            windows = fan_out(app, recipe(path, *run), out, settings.stale_s)
        else:
            windows = None
        info = predict_orthomosaic(path, out, stem, *run, window=args.window_px, run_windows=windows)
    except (RasterError, FanOutError, ValueError) as exc:
        progress(*position, path.name, str(exc))
        return 1
    finally:
        if app is not None:
            app.close()
    progress(*position, path.name, None, f"ok orthomosaic {info['size']['width']}x{info['size']['height']} at "
             f"{info['georeference']['gsd_cm']:.3g} cm/px, {info['windows']} windows, "
             f"{info['timings_ms']['total']:.0f} ms, max level {info['max_level']}"
             + (f", windows on {len(info['workers'])} worker(s)" if app is not None else ""))
    return 0


def _photo_georef(args, path: Path, result, info: dict, out: Path, stem: str, table, rule) -> dict:
    """The photo's georeference (app.geo: its GPS/XMP tags under --altitude-m, --focal-mm, --sensor-width-mm);
    with a footprint, ``NAME.geojson`` (the footprint, the landing zones and the probable people and vehicles
    with their expected counts, app.geo.objects, as points) is written too, and the objects (in pixels) go into
    ``info["probable_objects"]``."""
    from app.geo.features import collection, footprint_feature, geojson_bytes, object_features, photo_zone_features
    from app.geo.footprint import georeference, pixel_to_wgs84
    from app.geo.metadata import read_geotags
    from app.geo.objects import assessed_objects
    from app.prediction import _write

    height, width = result.class_ids.shape

    manual = {"altitude_agl_m": args.altitude_m, "focal_length_mm": args.focal_mm,
              "sensor_width_mm": args.sensor_width_mm}
    georef = georeference(read_geotags(path.read_bytes()), {k: v for k, v in manual.items() if v is not None},
                          width, height)
    if georef["footprint"] is not None:
        props = {"name": stem, "max_level": info["max_level"], "level_shares": info["level_shares"],
                 "gsd_cm": georef["gsd_cm"], "sources": georef["sources"], "notes": georef["notes"]}
        objects = assessed_objects(result.class_ids, result.tails, result.probs, table, rule, georef["gsd_cm"] / 100,
                                   result.domain.in_domain if result.domain else None)
        info["probable_objects"] = objects
        fc = collection(stem, [footprint_feature(georef["footprint"], props),
                               *photo_zone_features(georef, width, height, info["landing_zones"], stem),
                               *object_features(lambda c, r: pixel_to_wgs84(georef, width, height, c, r), objects,
                                                stem)])
        _write(out / f"{stem}.geojson", geojson_bytes(fc))
    return georef


@commands.command(
    "predict", "class, risk and confidence maps for images (a georeferenced GeoTIFF: COGs + GeoJSON)",
    opt("images", nargs="+"),
    opt("--out", required=True),
    model_options,
    opt("--buffers", choices=("default", "none"), default="default",
        help="safety buffers after the decision rule: default grows people by 2 m and level 4 by 1 m "
             "where the ground scale is known (else 16 / 8 px); none: the bare map"),
    opt("--alpha", type=float, default=0.5, help="overlay opacity of the risk colours"),
    opt("--window-px", type=int, default=2048, help="georeferenced GeoTIFFs (orthomosaics): read and run in "
        "windows of this many pixels (default 2048); outputs are COGs and GeoJSON (docs/geo.md)"),
    zone_options,
)
def cmd_predict(args) -> int:
    from app.imaging import ImageError, read_image
    from app.prediction import assess, landing_zones, summary, write_outputs
    from app.risk.buffers import buffers_by_name

    buffers = buffers_by_name(args.buffers)
    zone_params = _zone_params(args)
    segmenter, table, rule = _segmenter(args), _table(args), _rule(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = 0
    stems: set[str] = set()
    for i, name in enumerate(args.images, 1):
        path = Path(name)
        stem = path.stem if path.stem not in stems else f"{path.stem}-{i}"
        stems.add(stem)
        if _orthomosaic(path):
            failed += _predict_orthomosaic(args, path, out, stem, (segmenter, table, rule, buffers, zone_params),
                                           (i, len(args.images)))
            continue
        try:
            image = read_image(path)
        except ImageError as exc:
            failed += 1
            progress(i, len(args.images), path.name, str(exc))
            continue
        scale = _scale_for(args, path, image.shape[1], image.shape[0])
        result = assess(image, segmenter, table, scale, rule, buffers)
        info = summary(result, segmenter, table, str(path))
        try:
            info.update(landing_zones(result, zone_params, scale))
        except ValueError as exc:  # e.g. --zone-radius-m without any ground scale
            failed += 1
            progress(i, len(args.images), path.name, f"landing zones: {exc}")
            info.update({"landing_zones": [], "landing_zone_search": {"error": str(exc)}})
        info["georeference"] = _photo_georef(args, path, result, info, out, stem, table, rule)
        write_outputs(image, result, out, stem, info, alpha=args.alpha)
        total = sum(result.timings_ms.values())
        progress(i, len(args.images), path.name, None, f"ok {total:.0f} ms, max level {info['max_level']}")
    return EXIT_INPUT_ERROR if failed else 0


@commands.command(
    "evaluate", "metrics against id labels",
    opt("--images", required=True),
    opt("--labels", required=True),
    opt("--split", help="file of stems to evaluate (e.g. val.txt)"),
    opt("--limit", type=int, help="only the first N pairs"),
    opt("--json", help="write the metrics JSON here"),
    opt("--plots", help="write confusion-matrix and IoU plots into this directory"),
    opt("--write-card", action="store_true", help="store the metrics in the evaluated model's card"),
    opt("--record-cpu", action="store_true",
        help="store this CPU's headline figures in the card under metrics_by_cpu.<int8 path> (keeps the other "
             "CPU kinds' and the full metrics); --write-card does it too"),
    opt("--decision-curve", action="store_true",
        help="also sweep the decision rule's level-4/5 threshold (trade-off curve in the JSON and plots)"),
    model_options,
    zone_options,
)
def cmd_evaluate(args) -> int:
    from app.evaluation import (
        cpu_headline,
        decision_curve_rules,
        evaluate,
        find_pairs,
        format_summary,
        report,
        rule_report,
        write_plots,
    )

    images, labels = Path(args.images), Path(args.labels)
    for d in (images, labels):
        if not d.is_dir():
            raise CommandError(f"{d}: not a directory")
    stems = None
    if args.split:
        stems = [s.strip() for s in Path(args.split).read_text().splitlines() if s.strip()]
    pairs = find_pairs(images, labels, stems)
    if args.limit:
        pairs = pairs[: args.limit]
    if not pairs:
        raise CommandError(f"no image in {images} has a label of the same stem in {labels}")
    zone_params = _zone_params(args)
    segmenter, table, rule = _segmenter(args), _table(args), _rule(args)
    curve = decision_curve_rules() if args.decision_curve else []
    state = evaluate(pairs, segmenter, on_progress=progress, table=table, zone_params=zone_params,
                     scale_for=lambda path, w, h: _scale_for(args, path, w, h), rules=[rule, *curve])
    if not state.images:
        raise CommandError("no image could be evaluated")
    result = report(state, table, segmenter)
    result["decision"] = rule_report(state, [rule])[0]
    if curve:
        result["decision_curve"] = rule_report(state, curve)
    print(format_summary(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    if args.plots:
        write_plots(result, Path(args.plots))
    if args.write_card or args.record_cpu:
        from app.ml.model_card import record_cpu_figures, write_card_section

        if args.write_card:
            write_card_section(segmenter.model_path, "metrics", result)
        record_cpu_figures(segmenter.model_path, result["cpu"]["int8_path"], cpu_headline(result))
    return EXIT_INPUT_ERROR if state.errors else 0
