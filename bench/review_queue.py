"""Does the review queue send annotators to the model's mistakes? The ranking measured without any training.

The gallery's "most uncertain first" sort and review walk (app/services/media.py) order images by their review
priority (app/risk/review.py), and the mask editor's ``n`` walks each image's review regions. An annotator who
corrects the first N images of that order fixes the maps of record of those N images: the corrected map is what
reports, landing zones and exports use from then on. This bench measures how much of the model's error those N
images hold, against N images drawn at random, on labelled images the model never trained on (``val.txt`` by
default):

- **Prediction**: the shipped int8 model (or ``--model``) predicts each image as the app does for an image without
  a ground scale (``Segmenter.predict``, default plan); its risk map is the class map's levels under the paper's
  table raised by the shipped decision rule (``apply_rule``, as the risk layer shows it).
- **Scores** per image: ``review`` (``review_score``: the queue's order) and ``uncertainty`` (the domain check's
  mean ``1 - top-1 calibrated p``).
- **Errors** per image against its SDD label (labelled pixels only): ``class`` (pixels of the wrong class),
  ``under`` (pixels whose risk level is called lower than the truth: the errors that err on the unsafe side) and
  ``unsafe`` (true level-4/5 pixels called level <= 1: the worst error, a person called safe).
- **Error recall at N**: the share of the set's errors of each kind that the first N images of an order hold.
  ``oracle`` orders by the errors themselves (the best any score could do), ``random`` is the mean over
  ``--draws`` seeded random orders (its expectation is N/P exactly), with the 5th and 95th percentiles of the
  draws and ``p``: the share of random draws that hold at least as much as the score's order (a one-sided
  permutation p-value; 0 means none of the draws did).
- **Rank correlation** (Spearman) between each score and each error rate (errors / labelled pixels).
- **Regions** (the editor's ``n``): per image the union of its review regions' boxes, its share of the image's
  area and of its ``class`` and ``under`` errors; pooled over the set as ``lift`` (error share / area share:
  1 means the boxes are no better than any box of that size).

    .venv/bin/python bench/review_queue.py [--split ../shared/data/sdd/val.txt] [--model M] [--n 5 10 20]
        [--draws 20000] [--json docs/bench/review_queue_v4_int8.json] [--plot docs/bench/review_queue_v4_int8.png]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.evaluation import find_pairs  # noqa: E402
from app.imaging import read_image, read_label  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.ml.segmenter import Segmenter  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.risk.decision import apply_rule, default_rule, tail_probabilities  # noqa: E402
from app.risk.maps import risk_map  # noqa: E402
from app.risk.review import review_score  # noqa: E402
from app.risk.tables import default_table  # noqa: E402
from app.risk.taxonomy import NUM_CLASSES  # noqa: E402
from bench.outputs import command_line, save, save_figure  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCORES = ("review", "uncertainty")
ERRORS = ("class", "under", "unsafe")


def image_row(seg: Segmenter, image_path: Path, label_path: Path, table, rule) -> dict:
    """One image's scores, error counts and review-region coverage (module docstring)."""
    image = read_image(image_path)
    label = read_label(label_path, image.shape[:2])
    pred = seg.predict(image)
    review = review_score(pred.probs, table, rule)
    valid = label < NUM_CLASSES
    truth = risk_map(np.where(valid, label, 0).astype(np.uint8), table)
    called = apply_rule(risk_map(pred.class_ids, table), tail_probabilities(pred.probs, table), rule)
    wrong = {"class": valid & (pred.class_ids != label), "under": valid & (called < truth),
             "unsafe": valid & (truth >= 4) & (called <= 1)}
    h, w = label.shape
    boxes = np.zeros((h, w), dtype=bool)
    for r in review.regions:
        x0, y0 = int(r["x"] * w), int(r["y"] * h)
        boxes[y0:y0 + max(1, round(r["h"] * h)), x0:x0 + max(1, round(r["w"] * w))] = True
    return {"stem": image_path.stem, "review": review.score, "uncertainty": pred.domain.score,
            "labelled": int(valid.sum()), "errors": {k: int(v.sum()) for k, v in wrong.items()},
            "regions": {"count": len(review.regions), "area": int(boxes.sum()),
                        "errors": {k: int((wrong[k] & boxes).sum()) for k in ("class", "under")}}}


def recall_at(order: np.ndarray, errors: np.ndarray, n: int) -> float:
    """Share of ``errors.sum()`` held by the first ``n`` images of ``order`` (0 when there are no errors)."""
    total = errors.sum()
    return float(errors[order[:n]].sum() / total) if total else 0.0


def spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman's rank correlation (average ranks for ties); None when either side is constant."""
    def ranks(x: np.ndarray) -> np.ndarray:
        order = np.argsort(x, kind="stable")
        r = np.empty(len(x))
        r[order] = np.arange(len(x), dtype=float)
        for v in np.unique(x):  # ties share their mean rank
            r[x == v] = r[x == v].mean()
        return r
    ra, rb = ranks(np.asarray(a, float)), ranks(np.asarray(b, float))
    if ra.std() == 0 or rb.std() == 0:
        return None
    return float(np.corrcoef(ra, rb)[0, 1])


def analyse(rows: list[dict], ns: list[int], draws: int, seed: int = 0) -> dict:
    """Error recall at each N for every score, the oracle and random draws; rank correlations; region lift."""
    p = len(rows)
    errs = {k: np.array([r["errors"][k] for r in rows], float) for k in ERRORS}
    rates = {k: errs[k] / np.array([max(r["labelled"], 1) for r in rows], float) for k in ERRORS}
    orders = {s: np.argsort([-r[s] for r in rows], kind="stable") for s in SCORES}
    rng = np.random.default_rng(seed)
    random_orders = np.argsort(rng.random((draws, p)), axis=1)
    recall = {}
    for n in sorted({min(n, p) for n in ns}):
        per = {}
        for k in ERRORS:
            rand = np.array([recall_at(o, errs[k], n) for o in random_orders])
            entry = {"oracle": recall_at(np.argsort(-errs[k], kind="stable"), errs[k], n),
                     "random": {"mean": float(rand.mean()), "p5": float(np.percentile(rand, 5)),
                                "p95": float(np.percentile(rand, 95)), "expected": n / p}}
            for s in SCORES:
                got = recall_at(orders[s], errs[k], n)
                entry[s] = {"recall": got, "p": float((rand >= got).mean())}
            per[k] = entry
        recall[str(n)] = per
    area = sum(r["regions"]["area"] for r in rows)
    pixels = sum(r["labelled"] for r in rows)
    lift = {}
    for k in ("class", "under"):
        held, total = sum(r["regions"]["errors"][k] for r in rows), errs[k].sum()
        lift[k] = {"error_share": float(held / total) if total else None,
                   "area_share": area / pixels if pixels else None,
                   "lift": float(held / total) / (area / pixels) if total and area else None}
    return {"images": p, "recall": recall,
            "spearman": {s: {k: spearman(np.array([r[s] for r in rows]), rates[k]) for k in ERRORS}
                         for s in SCORES},
            "totals": {k: int(errs[k].sum()) for k in ERRORS}, "labelled_pixels": int(pixels),
            "regions": lift}


def curves(rows: list[dict], draws: int) -> dict:
    """Error recall for every N = 0..P (the plot's lines)."""
    return analyse(rows, list(range(1, len(rows) + 1)), draws)["recall"]


def plot(result: dict, path: Path) -> Path:
    from app.risk.plots import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    rec = result["curves"]
    ns = [0] + sorted(int(n) for n in rec)
    titles = {"class": "wrong-class pixels", "under": "pixels called below their true level",
              "unsafe": "true level 4/5 called level <= 1"}
    for ax, k in zip(axes, ERRORS):
        def line(get, k=k):
            return [0.0] + [get(rec[str(n)][k]) for n in ns[1:]]
        ax.fill_between(ns, line(lambda e: e["random"]["p5"]), line(lambda e: e["random"]["p95"]), color="grey",
                        alpha=0.25, label="random, 5-95 %")
        ax.plot(ns, line(lambda e: e["random"]["mean"]), "--", color="grey", label="random, mean")
        ax.plot(ns, line(lambda e: e["oracle"]), ":", color="black", label="oracle (by the errors)")
        ax.plot(ns, line(lambda e: e["review"]["recall"]), "-", color="tab:red", label="review priority (queue)")
        ax.plot(ns, line(lambda e: e["uncertainty"]["recall"]), "-", color="tab:blue", label="domain uncertainty")
        ax.set_title(f"{titles[k]} ({result['analysis']['totals'][k]:,} px)", fontsize=9)
        ax.set_xlabel("images corrected, first N of the order")
        ax.set_ylabel("share of the set's errors in them")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    m = result["model"]
    fig.suptitle(f"review queue vs random on {result['analysis']['images']} unseen images, {m['name']} "
                 f"v{m['version']} ({result['cpu']['model']})", fontsize=9)
    return save_figure(fig, path)


def print_summary(result: dict) -> None:
    a = result["analysis"]
    print(f"{a['images']} images; error totals " + ", ".join(f"{k} {v:,}" for k, v in a["totals"].items()))
    print("N   errors  review (p)       uncertainty (p)  random mean [p5, p95]  oracle")
    for n, per in a["recall"].items():
        for k, e in per.items():
            print(f"{n:<3s} {k:7s} {e['review']['recall']:.3f} ({e['review']['p']:.3f})  "
                  f"{e['uncertainty']['recall']:.3f} ({e['uncertainty']['p']:.3f})  {e['random']['mean']:.3f} "
                  f"[{e['random']['p5']:.3f}, {e['random']['p95']:.3f}]  {e['oracle']:.3f}")
    for s, per in a["spearman"].items():
        print(f"spearman {s}: " + ", ".join(f"{k} {'-' if v is None else f'{v:+.3f}'}" for k, v in per.items()))
    for k, r in a["regions"].items():
        if r["lift"] is not None:
            print(f"regions: {r['area_share']:.3f} of the area hold {r['error_share']:.3f} of the {k} errors "
                  f"(lift {r['lift']:.2f})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "sdd"))
    ap.add_argument("--split", help="stems to rank (default: DATA/val.txt, images the model never trained on)")
    ap.add_argument("--model", help="ranking model (default: the shipped int8 model)")
    ap.add_argument("--n", type=int, nargs="+", default=[5, 10, 20])
    ap.add_argument("--draws", type=int, default=20000, help="random orders to compare with")
    ap.add_argument("--limit", type=int, help="only the first N images (smoke tests)")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--json")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    data = Path(args.data)
    stems = Path(args.split or data / "val.txt").read_text().split()[: args.limit]
    pairs = find_pairs(data / "images", data / "labels", stems)
    seg = Segmenter.from_path(resolve_model(args.model), threads=args.threads)
    table, rule = default_table(), default_rule()
    t0, rows = time.perf_counter(), []
    for i, (img, lab) in enumerate(pairs, 1):
        rows.append(image_row(seg, img, lab, table, rule))
        print(f"[{i}/{len(pairs)}] {img.name} review {rows[-1]['review']:.3f}", flush=True)
    result = {"protocol": "bench/review_queue.py docstring", "cpu": cpu_info(), "data": str(data),
              "split": args.split or "val.txt", "draws": args.draws,
              "model": {"name": seg.card.name, "version": seg.card.version, "sha256": seg.card.sha256},
              "rule": rule.label(), "seconds": round(time.perf_counter() - t0, 1), "rows": rows,
              "analysis": analyse(rows, args.n, args.draws), "curves": curves(rows, min(args.draws, 2000))}
    print_summary(result)
    save(result, args.json, args.plot, plot, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
