"""Geographic commands over ``groundrisk predict``'s outputs, no database: ``mosaic`` (one risk GeoTIFF of the
photos it placed on the ground, :class:`app.geo.mosaic.Mosaic`: the grid, the worst level where footprints
overlap and the size cap are the server's ``export.tif``'s, docs/geo.md).

A result that cannot be drawn (not JSON, no footprint, its risk map missing, an orthomosaic, which is a
georeferenced raster already) prints one progress line naming it, the others are still drawn, and the exit code
is 2.
"""

from __future__ import annotations

import json
from pathlib import Path

from app.cli.common import EXIT_INPUT_ERROR, CommandError, CommandGroup, opt, progress

commands = CommandGroup()


def _results(names: list[str]) -> list[Path]:
    """``NAME.json`` files: the ones named, and those in the folders named."""
    out: list[Path] = []
    for name in names:
        path = Path(name)
        out += sorted(path.glob("*.json")) if path.is_dir() else [path]
    return out


def _drawable(path: Path) -> tuple[dict, Path]:
    """(the photo's georeference, its ``NAME.risk.png``) from ``predict``'s ``NAME.json``; ValueError says why not."""
    try:
        info = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"not a predict result ({exc})") from None
    if not isinstance(info, dict) or "georeference" not in info:
        raise ValueError("not a predict result (no georeference)")
    if info.get("kind") == "orthomosaic":
        raise ValueError("an orthomosaic: its NAME.risk.tif is georeferenced already")
    geo = info["georeference"]
    if not geo.get("footprint_metric"):
        raise ValueError("no footprint: " + ("; ".join(geo.get("notes") or []) or "position or scale unknown"))
    risk = path.with_name((info.get("files") or {}).get("risk", f"{path.stem}.risk.png"))
    if not risk.is_file():
        raise ValueError(f"its risk map {risk.name} is missing")
    return geo, risk


@commands.command(
    "mosaic", "one risk GeoTIFF (COG) of the photos predict placed on the ground (worst level where they overlap)",
    opt("results", nargs="+", help="predict's NAME.json files, or the folders holding them"),
    opt("--out", required=True, help="the GeoTIFF to write"),
    opt("--resolution-m", type=float, help="cell size in metres (default: the finest GSD, coarsened to fit the "
                                           "size limit)"),
)
def cmd_mosaic(args) -> int:
    import cv2

    from app.geo.mosaic import Mosaic, MosaicError

    paths = _results(args.results)
    drawn, failed = [], 0
    for i, path in enumerate(paths, 1):
        try:
            drawn.append((path, *_drawable(path)))
        except ValueError as exc:
            failed += 1
            progress(i, len(paths), path.name, str(exc))
    if not drawn:
        raise CommandError("no result with a footprint and a risk map to make a mosaic of")
    try:
        mosaic = Mosaic([g["footprint_metric"] for _, g, _ in drawn], [g["gsd_cm"] / 100 for _, g, _ in drawn],
                        args.resolution_m)
    except MosaicError as exc:
        raise CommandError(str(exc)) from exc
    painted = []
    for path, geo, risk in drawn:
        levels = cv2.imread(str(risk), cv2.IMREAD_UNCHANGED)
        if levels is None or levels.ndim != 2 or levels.dtype != "uint8":
            failed += 1
            progress(paths.index(path) + 1, len(paths), path.name, f"{risk.name} is not a level map")
            continue
        mosaic.paint(levels, geo["footprint_metric"])
        painted.append(path.name)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    mosaic.write(out, {"GROUNDRISK_RESOLUTION_M": f"{mosaic.resolution_m:g}",
                       "GROUNDRISK_OVERLAP": "the worst level where photos overlap",
                       "GROUNDRISK_SOURCES": json.dumps(painted)})
    print(f"{out}: {mosaic.width}x{mosaic.height} cells of {mosaic.resolution_m:g} m in {mosaic.crs}"
          + (" (coarsened to fit the size limit)" if mosaic.coarsened else "") + f", {len(painted)} photo(s)")
    return EXIT_INPUT_ERROR if failed else 0
