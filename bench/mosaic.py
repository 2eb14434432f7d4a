"""A flight's risk mosaic (:class:`app.geo.mosaic.Mosaic`, what ``GET /api/flights/{id}/export.tif`` warps with):
time and peak memory of warping ``--photos`` overlapping 5472 x 3648 level maps (a DJI Phantom 4 Pro at 30 m:
0.82 cm/px, yaw -37.5 degrees, 20 m apart along the east) onto one grid and writing the COG. The level maps are
blocks of random levels (64 px squares); the grid takes the default resolution (the finest GSD, coarsened to fit
:data:`app.geo.mosaic.MAX_MOSAIC_PX`). Computing each photo's risk layer from its stored maps is not timed here.

    .venv/bin/python bench/mosaic.py [--photos 4]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.geo.footprint import footprint_polygons, nadir_corners, transformer  # noqa: E402
from app.geo.mosaic import Mosaic  # noqa: E402

W, H = 5472, 3648
GSD_M = 30 * 13.2 / (8.8 * W)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=int, default=4)
    args = ap.parse_args()
    e, n = transformer("EPSG:4326", "EPSG:32632").transform(8.5456, 47.3977)
    feet = []
    for i in range(args.photos):
        lon, lat = transformer("EPSG:32632", "EPSG:4326").transform(e + 20.0 * i, n)
        feet.append(footprint_polygons(lon, lat, nadir_corners(GSD_M, W, H, -37.5))[1])
    blocks = np.random.default_rng(0).integers(0, 6, (H // 64, W // 64), dtype=np.uint8)
    levels = np.kron(blocks, np.ones((64, 64), np.uint8))
    t0 = time.perf_counter()
    mosaic = Mosaic(feet, [GSD_M] * len(feet))
    for f in feet:
        mosaic.paint(levels, f)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        mosaic.write(Path(tmp) / "mosaic.tif")
    t2 = time.perf_counter()
    print(f"{args.photos} photos of {W}x{H}: grid {mosaic.width}x{mosaic.height} at {mosaic.resolution_m:.4f} m "
          f"(coarsened: {mosaic.coarsened}); warping {t1 - t0:.2f} s ({(t1 - t0) / len(feet):.2f} s a photo), "
          f"COG {t2 - t1:.2f} s, peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
