"""Accuracy against altitude: k x k mosaics of val images (the same ground from k times higher), with labels.

A k x k mosaic of SDD images each shrunk by k shows the ground at k times SDD's ground sampling distance,
as a flight k times higher with the same camera would. For k = 1..4 this runs the model two ways:

- ``downscale``: the whole image fitted into the working size (the behaviour without a known GSD);
- ``scale-aware``: the GSD is given (k x the median SDD GSD of the model card) and the segmenter's ``auto``
  plan scales and tiles the image so objects appear at training scale (app/ml/scale_policy.py).

Per k and policy: class and risk mIoU, person and car IoU, the share of true level-4/5 pixels predicted at
level <= 1 under argmax (``high_risk_called_safe``) and under the shipped decision rule
(``high_risk_called_safe_rule``), tiles and seconds; a plot of person IoU and called-safe against k.

    .venv/bin/python bench/altitude.py [--model M.onnx] [--data ../shared/data/sdd] [--mosaics 10]
                                       [--json docs/bench/altitude.json] [--plot docs/bench/altitude.png]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.imaging import read_image, read_label  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.ml.segmenter import Segmenter  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.risk.decision import apply_rule, default_rule, tail_probabilities  # noqa: E402
from app.risk.maps import risk_map  # noqa: E402
from app.risk.metrics import confusion_matrix, fold_confusion, summarize, under_predicted_share  # noqa: E402
from app.risk.tables import default_table  # noqa: E402
from app.risk.taxonomy import CLASS_NAMES, NUM_CLASSES, NUM_LEVELS  # noqa: E402
from app.training.dataset import mosaic  # noqa: E402
from bench.outputs import command_line, save, save_figure  # noqa: E402

POLICIES = ("downscale", "scale-aware")


def mosaics(images: list[np.ndarray], labels: list[np.ndarray], k: int, count: int, seed: int):
    """``count`` k x k mosaics of val pairs (each pair used once per k before any repeats)."""
    rng = np.random.default_rng(seed + k)
    order = [int(i) for i in rng.permutation(len(images))]
    while len(order) < count * k * k:
        order += [int(i) for i in rng.permutation(len(images))]
    for m in range(count):
        picks = order[m * k * k:(m + 1) * k * k]
        yield mosaic([images[i] for i in picks], [labels[i] for i in picks], k)


def run(model: Path, data: Path, ks: list[int], count: int, threads: int | None, seed: int = 0,
        limit: int | None = None) -> dict:
    seg = Segmenter.from_path(model, threads=threads)
    if seg.gsd_range is None:
        raise SystemExit(f"{model}: its card has no gsd section, so there is no scale-aware plan to measure")
    median_cm = seg.card.extra["gsd"]["estimate"]["native_cm_per_px"]["median"]
    stems = (data / "val.txt").read_text().split()[:limit]
    images = [read_image(data / "images" / f"{s}.jpg") for s in stems]
    labels = [read_label(data / "labels" / f"{s}.png", im.shape[:2]) for s, im in zip(stems, images)]
    table, rule = default_table(), default_rule()
    rows = []
    for k in ks:
        n = min(count, len(images)) if k == 1 else count
        cms = {p: np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64) for p in POLICIES}
        rule_cms = {p: np.zeros((NUM_LEVELS, NUM_LEVELS), dtype=np.int64) for p in POLICIES}
        stats = {p: {"seconds": 0.0, "tiles": 0} for p in POLICIES}
        for img, lab in mosaics(images, labels, k, n, seed):
            h, w = lab.shape
            for policy in POLICIES:
                gsd_m = k * median_cm / 100 if policy == "scale-aware" else None
                plan = seg.plan(w, h, gsd_m, "mosaic" if gsd_m else None)
                t0 = time.perf_counter()
                out = seg.predict(img, plan)
                stats[policy]["seconds"] += time.perf_counter() - t0
                stats[policy]["tiles"] += plan.tiles
                cms[policy] += confusion_matrix(lab, out.class_ids, NUM_CLASSES)
                levels = apply_rule(risk_map(out.class_ids, table), tail_probabilities(out.probs, table), rule)
                rule_cms[policy] += confusion_matrix(risk_map(lab, table), levels, NUM_LEVELS)
        for policy in POLICIES:
            classes = summarize(cms[policy])
            risk_cm = fold_confusion(cms[policy], table.levels, NUM_LEVELS)
            iou = classes["per_class_iou"]
            rows.append({"k": k, "policy": policy, "images": n, "gsd_cm": round(k * median_cm, 3),
                         "class_miou": classes["miou"], "risk_miou": summarize(risk_cm)["miou"],
                         "person_iou": iou[CLASS_NAMES.index("person")], "car_iou": iou[CLASS_NAMES.index("car")],
                         "high_risk_called_safe": under_predicted_share(risk_cm, (4, 5), 1),
                         "high_risk_called_safe_rule": under_predicted_share(rule_cms[policy], (4, 5), 1),
                         "seconds_per_image": stats[policy]["seconds"] / n,
                         "tiles_per_image": stats[policy]["tiles"] / n})
            r = rows[-1]
            print(f"k={k} {policy:11s} class mIoU {r['class_miou']:.3f} risk mIoU {r['risk_miou']:.3f} "
                  f"person IoU {r['person_iou'] or 0:.3f} car IoU {r['car_iou'] or 0:.3f} "
                  f"4/5 called safe {r['high_risk_called_safe']:.3f} (rule {r['high_risk_called_safe_rule']:.3f})  "
                  f"{r['seconds_per_image']:.2f} s/img "
                  f"{r['tiles_per_image']:.1f} tiles", flush=True)
    return {"model": {"name": seg.card.name, "version": seg.card.version, "sha256": seg.card.sha256},
            "rule": rule.to_dict(),
            "median_sdd_gsd_cm": median_cm, "mosaics_per_k": count, "seed": seed, "cpu": cpu_info(),
            "threads": threads, "rows": rows}


def plot(result: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for policy, style in zip(POLICIES, ("o--", "s-")):
        rows = [r for r in result["rows"] if r["policy"] == policy]
        ks = [r["k"] for r in rows]
        axes[0].plot(ks, [r["person_iou"] or 0 for r in rows], style, label=policy)
        axes[1].plot(ks, [r["car_iou"] or 0 for r in rows], style, label=policy)
        axes[2].plot(ks, [100 * r["high_risk_called_safe"] for r in rows], style, label=f"{policy}, argmax")
        axes[2].plot(ks, [100 * r["high_risk_called_safe_rule"] for r in rows], style, alpha=0.5,
                     label=f"{policy}, decision rule")
    for ax, title in zip(axes, ("person IoU", "car IoU", "level 4/5 called level <= 1 (%)")):
        ax.set_title(title)
        ax.set_xlabel("k (altitude x SDD's)")
        ax.set_xticks(sorted({r["k"] for r in result["rows"]}))
        ax.grid(alpha=0.3)
    axes[0].legend()
    axes[2].legend(fontsize=7)
    m = result["model"]
    fig.suptitle(f"{m['name']} v{m['version']}: k x k mosaics of val images ({result['cpu']['model']})", fontsize=9)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="ONNX model (default: the shipped model)")
    ap.add_argument("--data", default="../shared/data/sdd")
    ap.add_argument("--k", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--mosaics", type=int, default=10, help="mosaics per k (k = 1: val images)")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--limit", type=int, help="only the first N val images (smoke tests)")
    ap.add_argument("--json")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    result = run(resolve_model(args.model), Path(args.data), args.k, args.mosaics, args.threads, limit=args.limit)
    save(result, args.json, args.plot, plot, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
