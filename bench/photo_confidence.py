"""What upsample_argmax's confidence (a lower bound of the softmax, not every plane upsampled) changes against the
exact full-resolution softmax it replaced, on SDD val photos run as a prediction job runs them (no ground scale).

Per image: the class ids of both (they must be the same bits), the stored 8-bit confidence's difference in steps
(today's minus the new: never negative if the bound holds), the share of pixels that fall below the landing zones'
``confidence_threshold`` (0.5) only now, and the landing zones (shipped rule and buffers, the server's default
parameters without a ground scale) with either confidence on the same risk map: how many, whether the best zone is
the same (or how far it moved), the largest score change. The reference is the test suite's
:func:`tests.ml.test_upsample_argmax.full_upsample`.

    .venv/bin/python bench/photo_confidence.py [--model M.onnx] [--data ../shared/data/sdd] [--split val.txt]
                                               [--limit N] [--json OUT]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.imaging import decode_image  # noqa: E402
from app.maps.zones import make_params  # noqa: E402
from app.ml.segmenter import Segmenter  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.prediction import assess, landing_zones, plan_for  # noqa: E402
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS  # noqa: E402
from app.risk.decision import default_rule  # noqa: E402
from app.risk.render import quantize_confidence  # noqa: E402
from app.risk.tables import default_table  # noqa: E402
from app.risk.zone_params import ZoneParams  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402
from tests.ml.test_upsample_argmax import full_upsample  # noqa: E402


def one(seg: Segmenter, path: Path, params: ZoneParams) -> tuple[dict, np.ndarray]:
    """One photo's figures and its histogram of |steps|."""
    rgb = decode_image(path.read_bytes(), path.name)
    height, width = rgb.shape[:2]
    result = assess(rgb, seg, default_table(), None, default_rule(), DEFAULT_BUFFERS)
    logits = seg.logits(rgb, plan_for(seg, width, height, None)) / np.float32(seg.temperature)
    ref_ids, ref_conf = full_upsample(logits, width, height)
    new_q, ref_q = quantize_confidence(result.confidence).astype(np.int16), quantize_confidence(ref_conf)
    steps = ref_q - new_q
    threshold = params.confidence_threshold
    zones = {name: landing_zones(replace(result, confidence=conf), params)["landing_zones"]
             for name, conf in (("today", ref_conf), ("new", result.confidence))}
    best = {name: (z[0]["x"], z[0]["y"]) if z else None for name, z in zones.items()}
    scores = [b["score"] - a["score"] for a, b in zip(zones["today"], zones["new"])]
    return {"image": path.stem, "ids_differing": int((result.class_ids != ref_ids).sum()),
            "mean_abs_steps": float(np.abs(steps).mean()), "max_steps": int(np.abs(steps).max()),
            "above_today": int((steps < 0).sum()), "unchanged_share": float((steps == 0).mean()),
            "newly_uncertain_share": float(((result.confidence < threshold) & (ref_conf >= threshold)).mean()),
            "no_longer_uncertain": int(((result.confidence >= threshold) & (ref_conf < threshold)).sum()),
            "zones": {name: len(z) for name, z in zones.items()}, "best_zone_same": best["today"] == best["new"],
            "best_zone_moved_px": float(np.hypot(*np.subtract(best["new"], best["today"])))
            if best["today"] and best["new"] else None,
            "score_change_max": max(scores, default=0.0)}, np.bincount(np.abs(steps).ravel(), minlength=256)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    ap.add_argument("--data", default=str(Path(__file__).resolve().parent.parent.parent / "shared/data/sdd"))
    ap.add_argument("--split", default="val.txt")
    ap.add_argument("--limit", type=int)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    data = Path(args.data)
    stems = (data / args.split).read_text().split()[: args.limit]
    seg = Segmenter.from_path(resolve_model(args.model), threads=1)
    params = make_params()  # the server's defaults without a ground scale
    rows, hist = [], np.zeros(256, np.int64)
    for stem in stems:
        row, h = one(seg, data / "images" / f"{stem}.jpg", params)
        rows.append(row)
        hist += h
        print(row)
    cum = np.cumsum(hist) / hist.sum()
    out = {"model": f"{seg.card.name} {seg.card.version}", "images": len(rows), "pixels": int(hist.sum()),
           "ids_differing": sum(r["ids_differing"] for r in rows), "above_today": sum(r["above_today"] for r in rows),
           "mean_abs_steps": float((hist * np.arange(256)).sum() / hist.sum()),
           "max_steps": int(np.flatnonzero(hist)[-1]),
           "within_steps": {str(k): float(cum[k]) for k in (0, 1, 2, 4, 8, 16, 32)},
           "p99_steps": int(np.searchsorted(cum, 0.99)), "p999_steps": int(np.searchsorted(cum, 0.999)),
           "worst_image_mean_abs_steps": max(r["mean_abs_steps"] for r in rows),
           "newly_uncertain_share": float(np.mean([r["newly_uncertain_share"] for r in rows])),
           "no_longer_uncertain": sum(r["no_longer_uncertain"] for r in rows),
           "zones_today": sum(r["zones"]["today"] for r in rows), "zones_new": sum(r["zones"]["new"] for r in rows),
           "best_zone_same": sum(r["best_zone_same"] for r in rows),
           "best_zone_moved_px_max": max((r["best_zone_moved_px"] or 0.0) for r in rows),
           "score_change_max": max(r["score_change_max"] for r in rows), "per_image": rows}
    print({k: v for k, v in out.items() if k != "per_image"})
    save(out, args.json, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
