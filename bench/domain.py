"""How well the validated-domain score separates SDD val from clearly out-of-domain images, and its threshold.

The score is the mean uncertainty of an image (app/ml/domain.py), from the default inference without a
ground scale (as for an image with no metadata). In-domain: the val images. Out of domain: frames of the
shared highway video (far above SDD's 5-30 m, another camera), k x k mosaics of val images (the ground
from k times higher, k = 2..4), and two made scenes: val images colour-inverted and defocused (Gaussian
blur, sigma 8 px). Per set: scores and the AUROC of val against it. The threshold is the 95th percentile of
the val scores; ``--write-card`` stores it, with the AUROCs, as the model card's ``domain`` section.

    .venv/bin/python bench/domain.py [--model M.onnx] [--json docs/bench/domain.json] [--write-card]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.imaging import read_image, read_label  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.ml.domain import uncertainty  # noqa: E402
from app.ml.model_card import write_card_section  # noqa: E402
from app.ml.segmenter import Segmenter  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.training.dataset import mosaic  # noqa: E402
from app.video.sampling import iter_frames  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
VIDEO = ROOT.parent / "shared" / "data" / "video" / "nadir_junction.mp4"
QUANTILE = 95


def auroc(inside: list[float], outside: list[float]) -> float:
    """P(score of an out-of-domain image > score of an in-domain one), ties counting half."""
    a, b = np.asarray(inside)[:, None], np.asarray(outside)[None, :]
    return float(((a < b) + 0.5 * (a == b)).mean())


def run(model: Path, data: Path, video: Path, threads: int | None, limit: int | None = None) -> dict:
    seg = Segmenter.from_path(model, threads=threads)

    def score(img: np.ndarray) -> float:
        return uncertainty(seg.predict(img).probs)

    stems = (data / "val.txt").read_text().split()[:limit]
    val = [read_image(data / "images" / f"{s}.jpg") for s in stems]
    labels = [read_label(data / "labels" / f"{s}.png", im.shape[:2]) for s, im in zip(stems, val)]
    rng = np.random.default_rng(0)
    sets = {"val": [score(im) for im in val]}
    if video.is_file():
        sets["video frames"] = [score(f[2]) for f in iter_frames(video, list(range(0, 177, 12)))]
    for k in (2, 3, 4):
        picks = [rng.choice(len(val), k * k) for _ in range(max(2, len(val) // 4))]
        sets[f"mosaic k={k}"] = [score(mosaic([val[i] for i in p], [labels[i] for i in p], k)[0]) for p in picks]
    sets["colour-inverted"] = [score(255 - im) for im in val]
    sets["defocused"] = [score(cv2.GaussianBlur(im, (0, 0), 8)) for im in val]
    threshold = float(np.percentile(sets["val"], QUANTILE))
    rows = {name: {"images": len(v), "median": float(np.median(v)), "min": float(np.min(v)), "max": float(np.max(v)),
                   **({} if name == "val" else {"auroc": auroc(sets["val"], v),
                                                "flagged": float(np.mean(np.asarray(v) > threshold))})}
            for name, v in sets.items()}
    for name, r in rows.items():
        extra = f"AUROC {r['auroc']:.3f}, flagged {r['flagged']:.0%}" if "auroc" in r else ""
        print(f"{name:16s} n={r['images']:3d} median {r['median']:.3f} [{r['min']:.3f}, {r['max']:.3f}] {extra}")
    return {"model": {"name": seg.card.name, "sha256": seg.card.sha256}, "score": "mean uncertainty (1 - top-1 p)",
            "threshold": threshold, "threshold_rule": f"{QUANTILE}th percentile of val", "sets": rows,
            "scores": sets, "cpu": cpu_info()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "sdd"))
    ap.add_argument("--video", default=str(VIDEO))
    ap.add_argument("--threads", type=int)
    ap.add_argument("--limit", type=int, help="only the first N val images (smoke tests)")
    ap.add_argument("--json")
    ap.add_argument("--write-card", action="store_true", help="store threshold and AUROCs in the model's card")
    args = ap.parse_args(argv)
    model = resolve_model(args.model)
    result = run(model, Path(args.data), Path(args.video), args.threads, args.limit)
    save(result, args.json, command=command_line(__file__, argv))
    if args.write_card:
        section = {k: result[k] for k in ("score", "threshold", "threshold_rule")} | {
            "auroc": {n: r["auroc"] for n, r in result["sets"].items() if "auroc" in r}, "bench": "bench/domain.py"}
        write_card_section(model, "domain", section)
    return 0


if __name__ == "__main__":
    sys.exit(main())
