"""The correction -> retrain loop, measured: does fine-tuning on N corrected images help, and does choosing them
by the gallery's "most uncertain first" order beat choosing them at random?

Protocol (SDD; every stem list goes into the JSON):

- **Start**: the shipped model's float source (``app.ml.model_card.float_weights_file`` of the default: the ONNX
  that a retrain fine-tunes from; the int8 file is its quantized copy and cannot be trained from). The runs
  recorded in docs/bench/corrections_*.json were made when the default was v3 (``groundrisk-lite0-v3.onnx``,
  ranked by its int8 copy), from ``corrections_altitude4.json`` on with v4; each JSON names its start and ranker.
- **New flight (pool)** and **test set**, by ``--pool-from``:
  ``val`` (default): the first ``--pool`` stems of val.txt (default 20) are the new flight and the rest of
  val.txt the test set: images the start model never trained on, so a correction carries new information;
  ``train``: the last ``--pool`` stems of train.txt, tested on val.txt (the first protocol: the start model
  was trained on those very labels, so a correction adds nothing and a fine-tune on a few of them mostly
  forgets; docs/bench/corrections.json). Either way the pool is disjoint from the test set and from the base
  and selection sets below, which are taken from the front of train.txt.
- **Altitude** (``--altitude-factor K``, default 1): the pool and test images are shrunk by K, the same ground
  as seen from K times higher with the same camera and no ground scale known (the default plan then runs
  them without upscaling, so objects reach the network K times smaller than in training): a new flight that
  differs from SDD, where a correction should teach the model more than an in-domain one does. Training
  fits every image into the working box as inference does (``AugmentConfig.working_box``), so the corrected
  copies train at the scale they are tested at.
- **Ranking**: each pool image is predicted by the shipped int8 model as the app does for an image without a
  ground scale (``Segmenter.predict`` with its default plan) and scored twice: the domain check's mean
  uncertainty (``1 - top-1 calibrated p``, app/ml/domain.py; strategy ``uncertainty``) and the review priority
  (app/risk/review.py: that uncertainty weighted towards level 4-5 pixels and pixels whose level the decision
  rule changes, under the paper's table and the shipped rule; strategy ``review``, the gallery's "most
  uncertain first" sort and review walk, app/services/media.py), and the doubt about possible people and
  vehicles (``ReviewScore.high_doubt``: mean over pixels of ``(1 - top-1 p) * P(level >= 4)``; strategy
  ``safety``). Each takes the N highest scores (a stable
  sort, ties in pool order); strategy ``random`` takes N pool images with ``numpy.random.default_rng(seed)``
  for each seed of ``--random-seeds``. Strategy ``balanced`` takes the N in turn by ``safety`` (the highest
  not yet taken) and for coverage of the classes (:func:`balanced_order`), so N / 2 (rounded up) by safety:
  each pool image's doubt is split over the classes by their probabilities (``d_c = mean(u * p_c)``, which
  sums to the uncertainty score) and scaled by the pool's total doubt of that class, and the coverage pick is
  the image with the largest gain in ``sum_c sqrt(share of class c's doubt taken)`` (diminishing returns per
  class, every class counted alike as class mIoU counts them: a second image of doubtful grass adds less than
  the first of a doubtful roof; app/risk/review.py). The safety picks keep the people that a fine-tune
  otherwise forgets; the coverage picks are meant to keep the other classes.
- **Annotator**: a correction is the image's ground-truth SDD label (a perfect annotator).
- **Fine-tune** (mirrors app/services/retraining.py's ``retrain``): ``TrainConfig(init_from=<start ONNX>,
  pretrained=False, extra_train=<the N corrected pairs>, arch/input size from the start model's card,
  crop=min(384, w, h), batch=4, warmup_iters=5, bf16=False, freeze_bn=<retraining's: True>)``; the loss keeps
  the start model's class weights (its card's ``training.class_weights``, as every fine-tune does:
  ``app.training.train.start_class_weights``); ``--freeze-encoder`` trains the decode head only, ``--rare-prob``
  sets the share of crops centred on a rare class (default 0.6, as in the start model's training), ``--ema`` exports
  an exponential moving average of the weights instead of the last ones (TrainConfig.ema). The base set:
  retraining trains on accepted labels + ``data_root``'s train split cut to its first ``limit_base`` stems;
  here the base set is the first ``--base`` train stems (default 16, 0 = corrections only), written to a split
  file; ``--base-per-epoch M`` (replay, ``TrainConfig.base_per_epoch``) makes an epoch the corrections plus M
  base images' worth of crops drawn from all ``--base`` images, so a large base set neither dilutes the
  corrections nor lengthens the fine-tune (``--base 196 --base-per-epoch 16`` trains as many iterations, on
  the same share of corrected crops, as ``--base 16``). Every run has the
  same wall budget ``--max-minutes`` (default 3; ``epochs`` unset, so the time budget alone ends it, and the
  poly schedule runs over it) and, within a cell (below), the same training seed, so runs differ only in which
  images were corrected.
  One deviation from retraining: retraining validates on base val.txt images, and ``train`` keeps the
  checkpoint (``best.pt``) with the best validation class mIoU; here val.txt is the test set, so that
  selection is done on ``--select`` further train stems (default 4, disjoint from everything else; 0 = on the
  corrections, as retraining does without a base set). ``best.pt`` is exported with
  ``app.training.export.export_onnx`` and given a card (``build_card``/``write_card``) as retraining does.
- **Evaluation**: ``app.evaluation.evaluate`` + ``report`` on the test set (default plan, no ground scale) for the
  start model and every fine-tuned one, the same way: class mIoU, risk mIoU, person IoU and the share of true
  level-4/5 pixels predicted at level <= 1 (``high_risk_called_safe``, argmax). Per run: those, the gain over
  the start, iterations, and CPU (``time.process_time``, all threads) and wall minutes of the fine-tune + export.

- **Blends** (``--blend K..``): each fine-tuned model is also tested blended with its start, every weight
  ``K * start + (1 - K) * tuned`` (``app.training.train.blend_with_start``, a weight-space ensemble, WiSE-FT):
  a row's ``blended[K]`` holds those test metrics and gains over the start, and ``blended_summary[K]`` their
  summary as below (each blended run over its blended control). No training: one export and test per K.

- **Control** (``--n 0``): the same fine-tune on the base set alone, no correction (strategy ``none``): what the
  fine-tune itself does to the start model, so a run's gain *over the control* is what its corrections bought.
  With ``--epochs`` the control runs fewer iterations than a run with corrections (an epoch is 4 crops per
  training image); ``--max-minutes`` gives every run the same wall budget instead.

- **Repeats** (``--folds F``, ``--train-seeds T..``): with ``--folds 2`` each half of val.txt is the new flight
  once and the other half its test set; every run is repeated under each training seed (crop order and
  positions). A fold x training seed is a *cell*; the JSON's ``summary`` gives, per N and strategy, each cell's
  gain over the cell's control (random draws averaged within the cell) and, for the ranked strategies, the
  paired difference to random in the same cell: mean, standard deviation, per-cell values, and in how many
  cells the ranking beat random. That paired difference is the bench's answer to "does the queue pick better
  training images than random?"; the spread over cells and random draws is its noise floor.

    .venv/bin/python bench/corrections.py [--pool-from val] [--n 0 5 10] [--random-seeds 0 1] [--max-minutes 3]
        [--pool 20] [--folds 2] [--train-seeds 0 1] [--base 16] [--select 4]
        [--json docs/bench/corrections_val_pool.json] [--plot ...png]

More cells of the same comparison, run separately under other training seeds, are summarised together (no
training) by ``--combine A.json B.json [--json C.json --plot C.png]``; ``--against D.json`` pairs each run with
the same run (cell, strategy, random seed, N) of another recipe over the same cells (e.g. ``--base 16`` against
``--base 196 --base-per-epoch 16``): each recipe's gains over the start and their paired difference, per share
of the start kept (:func:`against`).

Smoke test (a pool of 4 val images, 2 test images, N = 1, one short epoch instead of the time budget):

    .venv/bin/python bench/corrections.py --limit-val 2 --pool 4 --n 1 --base 1 --select 1 --epochs 1 --batch 2
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.evaluation import evaluate, find_pairs, report  # noqa: E402
from app.imaging import read_image  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.ml.model_card import float_weights_file, load_card, write_card  # noqa: E402
from app.ml.segmenter import Segmenter  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.risk.decision import default_rule  # noqa: E402
from app.risk.review import balanced_order, review_score  # noqa: E402
from app.risk.tables import default_table  # noqa: E402
from app.services.retraining import RetrainOptions  # noqa: E402
from app.training.dataset import read_split  # noqa: E402
from app.training.export import build_card, export_onnx, load_checkpoint  # noqa: E402
from app.training.train import TrainConfig, blend_with_start, train  # noqa: E402
from bench.outputs import command_line, save, save_figure  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
METRICS = ("class_miou", "risk_miou", "person_iou", "high_risk_called_safe")
RANKED = ("uncertainty", "review", "safety")  # strategies that take the N highest scores
CHOSEN = (*RANKED, "balanced")  # strategies compared with random: the ranked ones and the batch pick


def choose(strategy: str, stems: list[str], scores, n: int, seed: int | None = None,
           doubts=None) -> list[str]:
    """The N pool stems an annotator corrects: the highest ``scores`` first (stable: ties keep pool order); for
    ``balanced`` :func:`balanced_order` of ``scores`` and ``doubts`` (one row of class doubts per stem); or a
    seeded random draw without replacement (returned in pool order)."""
    n = min(n, len(stems))
    if strategy in RANKED:
        return [stems[i] for i in sorted(range(len(stems)), key=lambda i: -scores[i])[:n]]
    if strategy == "balanced":
        return [stems[i] for i in balanced_order(scores, doubts, n)]
    if strategy == "random":
        picks = np.random.default_rng(seed).choice(len(stems), size=n, replace=False)
        return [stems[i] for i in sorted(int(i) for i in picks)]
    raise ValueError(f"unknown strategy {strategy!r}")


def val_metrics(seg: Segmenter, pairs) -> dict:
    """Class/risk mIoU, person IoU and level-4/5-called-safe of ``seg`` on ``pairs`` (app.evaluation), and for a
    closer look (not summarised): level-5-only called safe, the per-class and per-level IoUs and the level
    confusion matrix (pixels, rows true level)."""
    state = evaluate(pairs, seg)
    if state.errors:
        raise RuntimeError(f"evaluation errors: {state.errors}")
    r = report(state, default_table(), seg)
    return {"class_miou": r["classes"]["miou"], "risk_miou": r["risk"]["miou"], "person_iou": r["person_iou"],
            "high_risk_called_safe": r["high_risk_called_safe"], "images": r["images"],
            "detail": {"people_called_safe": r["people_called_safe"], "class_iou": r["classes"]["per_class_iou"],
                       "level_iou": r["risk"]["per_class_iou"], "level_confusion": r["risk"]["confusion"]}}


def flown_higher(data: Path, stems: list[str], k: float, out: Path) -> Path:
    """Copies of ``stems`` as if flown ``k`` times higher with the same camera: images area-averaged and labels
    (nearest) shrunk by ``k``, under ``out/images`` and ``out/labels``; returns ``out``."""
    import cv2

    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    for s in stems:
        img = cv2.imread(str(data / "images" / f"{s}.jpg"), cv2.IMREAD_COLOR)
        lab = cv2.imread(str(data / "labels" / f"{s}.png"), cv2.IMREAD_UNCHANGED)
        size = (round(img.shape[1] / k), round(img.shape[0] / k))
        cv2.imwrite(str(out / "images" / f"{s}.jpg"), cv2.resize(img, size, interpolation=cv2.INTER_AREA),
                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(out / "labels" / f"{s}.png"), cv2.resize(lab, size, interpolation=cv2.INTER_NEAREST))
    return out


def fine_tune(start: Path, data: Path, flight: Path, corrected: list[str], split_dir: Path, out: Path,
              args, train_seed: int) -> dict:
    """One retrain-style fine-tune from ``start`` on the ``corrected`` stems of ``flight`` (+ the base split of
    ``data``); the exported ONNX path, the training summary's headline and CPU/wall minutes."""
    card = load_card(start)
    w, h = card.input_width, card.input_height
    pairs = [(str(flight / "images" / f"{s}.jpg"), str(flight / "labels" / f"{s}.png")) for s in corrected]
    cfg = TrainConfig(data_root=str(data), train_split=str(split_dir / "base.txt"),
                      val_split=str(split_dir / "select.txt"), out_dir=str(out / "run"), arch=card.architecture,
                      pretrained=False, input_w=w, input_h=h, crop=min(args.crop, w, h), batch=args.batch,
                      epochs=args.epochs, max_minutes=None if args.epochs else args.max_minutes,
                      threads=args.threads, bf16=False, extra_train=pairs, init_from=str(start), warmup_iters=5,
                      seed=train_seed, lr=args.lr, freeze_bn=args.freeze_bn,
                      freeze_encoder=args.freeze_encoder, rare_prob=args.rare_prob, ema=args.ema,
                      base_per_epoch=args.base_per_epoch)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    summary = train(cfg)
    model, _ = load_checkpoint(out / "run" / "best.pt")
    onnx_path = export_like(model, card, out / "model.onnx", f"{len(corrected)} corrections + base split")
    cpu_min, wall_min = (time.process_time() - cpu0) / 60, (time.perf_counter() - wall0) / 60
    return {"onnx": onnx_path, "model": model, "card": card, "iterations": summary["iterations"],
            "epochs": summary["epochs"],
            "train_minutes": summary["minutes"], "train_images": summary["train_images"],
            "select_images": summary["val_images"], "cpu_minutes": cpu_min, "wall_minutes": wall_min,
            "best_select_class_miou": (summary["best"] or {}).get("classes", {}).get("miou")}


def export_like(model, card, path: Path, data: str) -> Path:
    """``model`` exported to ``path`` at ``card``'s input size, with a card naming its training ``data``."""
    onnx_path = export_onnx(model, path, card.input_height, card.input_width)
    write_card(build_card(onnx_path, card.architecture, card.name, f"{card.version}+bench", card.input_width,
                          card.input_height, training={"data": data}), onnx_path)
    return onnx_path


def blended_metrics(model, start: Path, card, keeps: list[float], out: Path, val_pairs, start_metrics: dict,
                    threads: int | None) -> dict:
    """Per share ``k`` of ``keeps``: the test metrics of the fine-tuned ``model`` blended with its ``start``
    (``blend_with_start``: weights ``k * start + (1 - k) * tuned``) and their gain over the start."""
    blends = {}
    for k in keeps:
        blended = blend_with_start(copy.deepcopy(model), str(start), k)
        path = export_like(blended, card, out / f"blend-{k:g}.onnx", f"blended with the start, keep {k:g}")
        val = val_metrics(Segmenter.from_path(path, threads=threads), val_pairs)
        blends[f"{k:g}"] = {"val": val, "gain": {m: _diff(val[m], start_metrics[m]) for m in METRICS}}
    return blends


def fold_sets(args, train_stems: list[str], val_all: list[str]) -> list[tuple[list[str], list[str]]]:
    """(pool, test) stems of each fold: from val, fold i's pool is the i-th block of ``--pool`` val stems and its
    test set the other val stems; from train, one fold (the last ``--pool`` train stems, tested on val)."""
    pool_size = args.pool or (20 if args.pool_from == "val" else 40)
    if args.pool_from == "train":
        if args.folds != 1:
            raise SystemExit("--folds applies to --pool-from val only")
        return [(train_stems[-pool_size:], val_all[: args.limit_val])]
    if args.folds * pool_size > len(val_all):
        raise SystemExit(f"{args.folds} folds of {pool_size} need {args.folds * pool_size} val stems")
    return [(val_all[i * pool_size:(i + 1) * pool_size],
             (val_all[: i * pool_size] + val_all[(i + 1) * pool_size:])[: args.limit_val]) for i in range(args.folds)]


def run(args) -> dict:
    data = Path(args.data)
    start = Path(args.start) if args.start else float_weights_file(resolve_model())
    train_stems = read_split(data, data / "train.txt")
    val_all = read_split(data, data / "val.txt")
    folds = fold_sets(args, train_stems, val_all)
    base = train_stems[: args.base]
    select = train_stems[args.base: args.base + args.select]
    for pool, val_stems in folds:
        if set(pool) & set(val_stems + base + select) or (args.pool_from == "train"
                                                            and len(base) + len(select) + len(pool) > len(train_stems)):
            raise SystemExit("pool, test, base and selection sets must be disjoint")

    ranker = Segmenter.from_path(resolve_model(args.ranker), threads=args.threads)
    table, rule = default_table(), default_rule()
    plan = [(s, None) for s in CHOSEN if s in args.strategies]
    plan += [("random", s) for s in args.random_seeds] if "random" in args.strategies else []
    rows, fold_records = [], []
    with tempfile.TemporaryDirectory(prefix="bench-corrections-") as tmp:
        work = Path(args.work_dir) if args.work_dir else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        flown = sorted({s for pool, val_stems in folds for s in pool + val_stems})
        flight = data if args.altitude_factor == 1 else flown_higher(data, flown, args.altitude_factor,
                                                                    work / "flight")
        (work / "base.txt").write_text("".join(f"{s}\n" for s in base))
        (work / "select.txt").write_text("".join(f"{s}\n" for s in select))
        for fold, (pool, val_stems) in enumerate(folds):
            scores, review, safety, doubts = [], [], [], []
            for s in pool:
                seg = ranker.predict(read_image(flight / "images" / f"{s}.jpg"))
                scores.append(seg.domain.score)
                priority = review_score(seg.probs, table, rule)
                review.append(priority.score)
                safety.append(priority.high_doubt)
                doubts.append([round(d, 6) for d in priority.class_doubt])
            ranking = {"uncertainty": scores, "review": review, "safety": safety, "balanced": safety}
            print(f"fold {fold}: pool of {len(pool)} ({args.pool_from}, flown x{args.altitude_factor:g}): "
                  f"uncertainty {min(scores):.3f} .. {max(scores):.3f}, review {min(review):.3f} .. "
                  f"{max(review):.3f} by {ranker.card.name} v{ranker.card.version}", flush=True)
            val_pairs = find_pairs(flight / "images", flight / "labels", val_stems)
            start_metrics = val_metrics(Segmenter.from_path(start, threads=args.threads), val_pairs)
            print(f"fold {fold} start: " + "  ".join(f"{k} {_f(start_metrics[k])}" for k in METRICS), flush=True)
            fold_records.append({"fold": fold, "pool_stems": pool, "val_stems": val_stems, "pool_scores": scores,
                                 "pool_review_scores": review, "pool_safety_scores": safety,
                                 "pool_class_doubts": doubts,
                                 "start": start_metrics})
            for train_seed in args.train_seeds:
                for n in args.n:
                    for strategy, seed in (plan if n else [("none", None)]):  # N = 0: the control, run once
                        chosen = choose(strategy, pool, ranking.get(strategy, scores), n, seed,
                                        doubts) if n else []
                        tag = f"f{fold}-t{train_seed}-{strategy}-n{n}" + ("" if seed is None else f"-s{seed}")
                        ft = fine_tune(start, data, flight, chosen, work, work / tag, args, train_seed)
                        after = val_metrics(Segmenter.from_path(ft.pop("onnx"), threads=args.threads), val_pairs)
                        model, card = ft.pop("model"), ft.pop("card")
                        blends = blended_metrics(model, start, card, args.blend, work / tag, val_pairs,
                                                 start_metrics, args.threads)
                        row = {"fold": fold, "train_seed": train_seed, "strategy": strategy, "seed": seed,
                               "n": len(chosen), "chosen": chosen,
                               "chosen_mean_uncertainty": _mean([scores[pool.index(s)] for s in chosen]),
                               "chosen_mean_review": _mean([review[pool.index(s)] for s in chosen]),
                               "chosen_mean_safety": _mean([safety[pool.index(s)] for s in chosen]),
                               "val": after, "gain": {k: _diff(after[k], start_metrics[k]) for k in METRICS}, **ft}
                        if blends:
                            row["blended"] = blends
                        rows.append(row)
                        print(_line(row), flush=True)
                        for k, b in blends.items():
                            print(_line({**row, "gain": b["gain"]}, f"keep {k}"), flush=True)
    result = {"protocol": "bench/corrections.py docstring", "data": str(data), "cpu": cpu_info(),
              "start_model": {"path": str(start.relative_to(ROOT) if start.is_relative_to(ROOT) else start),
                              "sha256": load_card(start).sha256},
              "ranker_model": {"name": ranker.card.name, "version": ranker.card.version,
                               "sha256": ranker.card.sha256},
              "uncertainty_score": "prediction.domain.score: mean (1 - top-1 calibrated p), default plan",
              "review_score": "app.risk.review.review_score under the paper's table and the shipped rule",
              "safety_score": "app.risk.review.review_score(...).high_doubt: mean (1 - top-1 p) * P(level >= 4)",
              "balanced": "in turn the highest safety score not taken and the image of most class coverage: class "
                          "doubts mean(u * p_c) as shares of the pool's, gain sum_c sqrt(share taken)",
              "pool_from": args.pool_from, "altitude_factor": args.altitude_factor,
              "settings": {"n": args.n, "max_minutes": None if args.epochs else args.max_minutes,
                           "epochs": args.epochs, "batch": args.batch, "crop": args.crop, "threads": args.threads,
                           "pool": len(folds[0][0]), "folds": len(folds), "base": len(base),
                           "select": len(select), "val_images": len(folds[0][1]), "warmup_iters": 5, "bf16": False,
                           "lr": args.lr, "freeze_bn": args.freeze_bn,
                           "freeze_encoder": args.freeze_encoder, "rare_prob": args.rare_prob,
                           "ema": args.ema, **({"base_per_epoch": args.base_per_epoch}
                                               if args.base_per_epoch is not None else {})},
              "seeds": {"random": args.random_seeds, "train": args.train_seeds},
              "base_stems": base, "select_stems": select, "folds": fold_records, "rows": rows,
              "summary": summarise(rows)}
    if args.blend:
        result.update(blend=args.blend, blended_summary=blended_summary(rows))
    return result


def combine(paths: list[str]) -> dict:
    """One result from the JSONs of runs of the same comparison: more cells (other training seeds) or more
    strategies in the same cells (a run of ``--strategies balanced`` alone is paired with the random draws and
    the control of an earlier run under the same training seeds); their rows together and the summary over all
    cells. Refuses runs whose settings (but for the list of N), start (by its sha256: the same file may lie
    elsewhere), ranker, folds or random seeds (where both drew) differ, or that hold the same run twice (fold,
    training seed, strategy, random seed and N)."""
    runs = [json.loads(Path(path).read_text()) for path in paths]
    first = runs[0]
    same = ("ranker_model", "pool_from", "altitude_factor", "base_stems", "select_stems")

    def settings(r: dict) -> dict:
        return {k: v for k, v in r["settings"].items() if k != "n"}

    def drew(r: dict) -> bool:
        return any(row["strategy"] == "random" for row in r["rows"])

    for path, r in zip(paths[1:], runs[1:]):
        differs = [k for k in same if r.get(k) != first.get(k)]
        differs += ["settings"] * (settings(r) != settings(first))
        differs += ["start_model"] * (r["start_model"]["sha256"] != first["start_model"]["sha256"])  # not its path
        differs += ["folds"] * ([f["pool_stems"] for f in r["folds"]] != [f["pool_stems"] for f in first["folds"]])
        differs += ["random seeds"] * (drew(r) and drew(first) and r["seeds"]["random"] != first["seeds"]["random"])
        if differs:
            raise SystemExit(f"{path} is not the same comparison as {paths[0]}: {', '.join(differs)} differ")
    rows = [row for r in runs for row in r["rows"]]
    keys = [(row["fold"], row["train_seed"], row["strategy"], row["seed"], row["n"]) for row in rows]
    if len(set(keys)) != len(keys):
        raise SystemExit("the runs hold the same run twice (fold, training seed, strategy, random seed, N): "
                         "combine runs of other training seeds or other strategies")
    result = {k: v for k, v in first.items() if k not in ("command", "rows", "summary")}
    result.update(combined_from=[{"json": path, "command": r.get("command"), "cpu": r["cpu"]}
                                 for path, r in zip(paths, runs)],
                  seeds={"random": next((r["seeds"]["random"] for r in runs if drew(r)), first["seeds"]["random"]),
                         "train": sorted({t for r in runs for t in r["seeds"]["train"]})},
                  rows=rows, summary=summarise(rows))
    if blended := blended_summary(rows):
        result.update(blend=[float(k) for k in blended], blended_summary=blended)
    return result


def against(result: dict, path: str) -> dict:
    """Paired, run by run, with another recipe's JSON over the same cells (``--against``: the same start,
    ranker, flight and random seeds, other settings): per share of the start kept (``"0"``, the fine-tuned
    models, and every ``--blend`` share both hold), N and strategy, each recipe's mean gain over the start with
    ``not_worse`` (its runs not worse than the start on the metric) and ``minus_other``, this run minus the
    other's (fold, training seed, strategy, random seed and N alike), with ``better``: in how many pairs this
    recipe was better (lower is better for ``high_risk_called_safe``)."""
    other = json.loads(Path(path).read_text())
    differs = [k for k in ("ranker_model", "pool_from", "altitude_factor") if other.get(k) != result.get(k)]
    differs += ["start_model"] * (other["start_model"]["sha256"] != result["start_model"]["sha256"])
    differs += ["folds"] * ([f["pool_stems"] for f in other["folds"]] != [f["pool_stems"] for f in result["folds"]])
    if differs:
        raise SystemExit(f"{path} is not run over the same cells: {', '.join(differs)} differ")

    def key(r: dict) -> tuple:
        return r["fold"], r["train_seed"], r["strategy"], r["seed"], r["n"]

    def compared(gains: list[tuple[dict, dict]]) -> dict:
        """This recipe's and the other's gains over the start, paired run by run."""
        out = {"runs": len(gains)}
        for k in METRICS:
            ours = [a[k] for a, b in gains if a[k] is not None and b[k] is not None]
            theirs = [b[k] for a, b in gains if a[k] is not None and b[k] is not None]
            diffs = [x - y for x, y in zip(ours, theirs)]
            out[k] = {"this": _mean(ours), "other": _mean(theirs),
                      "not_worse": [sum(1 for x in xs if not _better(-x, k)) for xs in (ours, theirs)],
                      "minus_other": {**_spread(diffs), "better": sum(1 for d in diffs if _better(d, k))}}
        return out

    theirs = {key(r): r for r in other["rows"]}
    pairs = [(r, theirs[key(r)]) for r in result["rows"] if key(r) in theirs]
    shares = [k for k in result.get("blended_summary", {}) if all(k in o.get("blended", {}) for _, o in pairs)]
    by_keep = {}
    for keep in ["0", *shares]:
        groups: dict = {}
        for r, o in pairs:
            ra, oa = (r, o) if keep == "0" else (r["blended"][keep], o["blended"][keep])
            groups.setdefault(str(r["n"]), {}).setdefault(r["strategy"], []).append((ra["gain"], oa["gain"]))
        by_keep[keep] = {n: {st: compared(g) for st, g in by_strategy.items()} for n, by_strategy in groups.items()}
    settings = {k: [result["settings"].get(k), other["settings"].get(k)]
                for k in sorted(set(result["settings"]) | set(other["settings"]))
                if result["settings"].get(k) != other["settings"].get(k)}
    settings.update({k: [f"{len(r[k])} ({r[k][0]}..{r[k][-1]})" if r[k] else "none" for r in (result, other)]
                     for k in ("base_stems", "select_stems") if result[k] != other[k]})
    return {"json": path, "command": other.get("command"), "differs": settings, "pairs": len(pairs),
            "by_keep": by_keep}


def summarise(rows: list[dict]) -> dict:
    """Per N and strategy, each cell's (fold x training seed) gain over that cell's control (over the start
    where the cell has no control; random draws averaged within the cell), and for the ranked strategies the
    paired difference to random in the same cell; mean, standard deviation and per-cell values of each, and
    ``better``: in how many cells a ranked strategy beat random on the metric (lower is better for
    ``high_risk_called_safe``)."""
    control = {(r["fold"], r["train_seed"]): r["gain"] for r in rows if r["strategy"] == "none"}
    cells: dict = {}
    for r in rows:
        if r["strategy"] == "none":
            continue
        base = control.get((r["fold"], r["train_seed"]))
        if control and base is None:
            continue  # a cell without its control is not compared
        gain = {k: _diff(r["gain"][k], base[k] if base else 0.0) for k in METRICS}
        cells.setdefault(r["n"], {}).setdefault(r["strategy"], {}).setdefault((r["fold"], r["train_seed"]), []) \
            .append(gain)
    out = {}
    for n, by_strategy in sorted(cells.items()):
        per_cell = {st: {cell: {k: _mean([g[k] for g in gains if g[k] is not None]) for k in METRICS}
                         for cell, gains in by_cell.items()} for st, by_cell in by_strategy.items()}
        entry = {st: {"over": "control" if control else "start", "cells": len(c),
                      **{k: _spread([v[k] for v in c.values()]) for k in METRICS}} for st, c in per_cell.items()}
        rand = per_cell.get("random", {})
        for st in CHOSEN:
            paired = {cell: {k: _diff(v[k], rand[cell][k]) for k in METRICS}
                      for cell, v in per_cell.get(st, {}).items() if cell in rand}
            if paired:
                entry[st]["minus_random"] = {
                    k: {**_spread([p[k] for p in paired.values()]),
                        "better": sum(1 for p in paired.values() if p[k] is not None and _better(p[k], k))}
                    for k in METRICS}
        out[str(n)] = entry
    return out


def blended_summary(rows: list[dict]) -> dict:
    """:func:`summarise` of the blended models, per share of the start kept (``--blend``): the shares every row
    was blended at ({} where a row was not blended)."""
    keeps = [k for k in rows[0].get("blended", {}) if all(k in r.get("blended", {}) for r in rows)] if rows else []
    return {k: summarise([{**r, "gain": r["blended"][k]["gain"]} for r in rows]) for k in keeps}


def _spread(xs: list[float | None]) -> dict:
    xs = [x for x in xs if x is not None]
    return {"mean": _mean(xs), "sd": float(np.std(xs, ddof=1)) if len(xs) > 1 else None, "values": xs}


def _better(gain: float, metric: str) -> bool:
    """Whether a gain (or a paired difference) is an improvement: lower is better for the safety figure.
    ``not _better(-gain, metric)`` is "not worse"."""
    return gain < 0 if metric == "high_risk_called_safe" else gain > 0


def _mean(xs: list[float]) -> float | None:
    return float(np.mean(xs)) if xs else None


def _diff(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def _f(x: float | None, signed: bool = False) -> str:
    if x is None or math.isnan(x):
        return "  -    "
    return f"{x:+.4f}" if signed else f"{x:.4f}"


def _line(r: dict, note: str = "") -> str:
    who = r["strategy"] + ("" if r["seed"] is None else f" s{r['seed']}") + (f" {note}" if note else "")
    return (f"f{r['fold']} t{r['train_seed']} N={r['n']:<3d} {who:12s} "
            + " ".join(_f(r["gain"][k], True) for k in METRICS)
            + f"  it {r['iterations']:4d}  cpu {r['cpu_minutes']:5.1f} min  wall {r['wall_minutes']:4.1f} min")


def print_table(result: dict) -> None:
    for fold in result["folds"]:
        s = fold["start"]
        print(f"fold {fold['fold']}: test {s['images']} images, start class mIoU {_f(s['class_miou'])}, risk mIoU "
              f"{_f(s['risk_miou'])}, person IoU {_f(s['person_iou'])}, 4/5 called safe "
              f"{_f(s['high_risk_called_safe'])}")
    print("\ngains over the start (f: fold, t: training seed)\n"
          "fold seed N    strategy     dclass  drisk   dperson d4/5safe  iters  cpu/wall")
    for r in result["rows"]:
        print(_line(r))
        for k, b in r.get("blended", {}).items():
            print(_line({**r, "gain": b["gain"]}, f"keep {k}"))
    _print_summary(result["summary"])
    for k, summary in result.get("blended_summary", {}).items():
        print(f"\nblended with the start, keep {k}:")
        _print_summary(summary)
    if "against" in result:
        a = result["against"]
        print(f"\nagainst {a['json']} ({a['pairs']} runs paired; differs: "
              + ", ".join(f"{k} {v[0]} vs {v[1]}" for k, v in a["differs"].items()) + ")")
        for keep, by_n in a["by_keep"].items():
            for n, entry in by_n.items():
                for st, e in entry.items():
                    print(f"keep {keep} N={n} {st:9s} {e['runs']:2d} runs, this / other (not worse), this - other "
                          "(better): " + "  ".join(
                              f"{_f(e[k]['this'], True)} ({e[k]['not_worse'][0]}) / {_f(e[k]['other'], True)} "
                              f"({e[k]['not_worse'][1]}), {_f(e[k]['minus_other']['mean'], True)} "
                              f"({e[k]['minus_other']['better']})" for k in METRICS))


def _print_summary(summary: dict) -> None:
    for n, entry in summary.items():
        for st, e in entry.items():
            print(f"N={n} {st:12s} over the {e['over']}, mean of {e['cells']} cells: "
                  + " ".join(_f(e[k]["mean"], True) for k in METRICS))
            if "minus_random" in e:
                m = e["minus_random"]
                print(f"     {st} - random: " + " ".join(f"{_f(m[k]['mean'], True)} (better in {m[k]['better']})"
                                                      for k in METRICS))


COLOURS = {"uncertainty": "tab:blue", "review": "tab:orange", "safety": "tab:red", "balanced": "tab:green",
           "random": "tab:grey", "none": "k"}
TITLES = ("class mIoU", "risk mIoU", "person IoU", "4/5 called safe (lower: safer)")


def plot(result: dict, path: Path) -> Path:
    """Per metric, every cell's gain (over its control where the run has one) by N and strategy, with the
    mean of the cells as a bar; for a run with ``--blend``, below it the mean gain over the start of each
    strategy's runs against the share of the start kept (0: the fine-tuned models, 1: the start)."""
    from app.risk.plots import pyplot

    plt = pyplot()
    blends = bool(result.get("blended_summary"))
    fig, grid = plt.subplots(2 if blends else 1, 4, figsize=(15, 7.4 if blends else 3.8), squeeze=False)
    groups = [(n, st, e) for n, entry in result["summary"].items() for st, e in entry.items()]
    over = groups[0][2]["over"] if groups else "start"
    if blends:
        _plot_blends(grid[1], result)
    for ax, key, title in zip(grid[0], METRICS, TITLES):
        for x, (_, st, e) in enumerate(groups):
            values = e[key]["values"]
            ax.plot([x + 0.08 * (i - (len(values) - 1) / 2) for i in range(len(values))], values, "o",
                    color=COLOURS.get(st, "k"), alpha=0.7)
            if e[key]["mean"] is not None:
                ax.plot([x - 0.3, x + 0.3], [e[key]["mean"]] * 2, "-", color=COLOURS.get(st, "k"), lw=2)
        ax.axhline(0, color="grey", lw=0.8)
        ax.set_xticks(range(len(groups)), [f"{st}\nN={n}" for n, st, _ in groups], fontsize=8)
        ax.set_title(f"{title}\ngain over the {over}", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    st = result["settings"]
    budget = f"{st['epochs']} epochs" if st.get("epochs") else f"{st['max_minutes']} min"
    start = Path(result["start_model"]["path"]).name
    fig.suptitle(f"fine-tune from {start}, {budget} each, base {st['base']} + N corrections; "
                 f"pool of {st['pool']} from {result['pool_from']}"
                 + (f" flown x{k:g} higher" if (k := result["altitude_factor"]) != 1 else "")
                 + f", test {st['val_images']} images; {st['folds']} fold(s) x {len(result['seeds']['train'])} "
                 f"training seed(s), one dot per cell ({result['cpu']['model']})", fontsize=9)
    return save_figure(fig, path)


def _plot_blends(axes, result: dict) -> None:
    """Per metric, each strategy's mean gain over the start (its runs at every N) against the share kept."""
    keeps = [0.0, *(float(k) for k in result["blended_summary"]), 1.0]
    by_strategy: dict = {}
    for r in result["rows"]:
        by_strategy.setdefault(r["strategy"], []).append(
            [r["gain"], *(b["gain"] for b in r["blended"].values()), dict.fromkeys(METRICS, 0.0)])
    for ax, key, title in zip(axes, METRICS, TITLES):
        for st, runs in by_strategy.items():
            means = [_mean([g[i][key] for g in runs if g[i][key] is not None]) for i in range(len(keeps))]
            ax.plot(keeps, means, "o-", color=COLOURS.get(st, "k"), label=f"{st} ({len(runs)} runs)")
        ax.axhline(0, color="grey", lw=0.8)
        ax.set_xlabel("share of the start's weights kept (0: fine-tuned, 1: start)", fontsize=8)
        ax.set_title(f"{title}\nmean gain over the start, blended", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "sdd"))
    ap.add_argument("--start", help="float ONNX to fine-tune from (default: the shipped model's float source)")
    ap.add_argument("--ranker", help="model whose uncertainty ranks the pool (default: the shipped int8 model)")
    ap.add_argument("--n", type=int, nargs="+", default=[5, 10, 20],
                    help="corrected images per run (0: the control, the fine-tune without corrections)")
    ap.add_argument("--random-seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[0],
                    help="training seeds: every run is repeated under each (``--train-seed 1`` still works)")
    ap.add_argument("--folds", type=int, default=1,
                    help="F: with --pool-from val, fold i takes the i-th block of P val stems as the pool and tests "
                         "on the rest (2 with P = 20: each half of val is the new flight once)")
    ap.add_argument("--pool-from", choices=("val", "train"), default="val",
                    help="the new flight: the first P val stems (the rest of val tests), or the last P train stems")
    ap.add_argument("--pool", type=int, help="P: its size (default 20 from val, 40 from train)")
    ap.add_argument("--altitude-factor", type=float, default=1.0,
                    help="K: the new flight (pool and test images) flown K times higher, i.e. shrunk by K "
                         "(default 1: as SDD was flown); the base set stays as it is")
    ap.add_argument("--base", type=int, default=16, help="the first B train stems are the base set (0: none)")
    ap.add_argument("--base-per-epoch", type=int, metavar="M",
                    help="replay: an epoch is the corrections plus M base images' worth of crops drawn from all "
                         "--base images (TrainConfig.base_per_epoch; default: every base image once)")
    ap.add_argument("--select", type=int, default=4, help="next S train stems choose best.pt (0: the corrections)")
    ap.add_argument("--max-minutes", type=float, default=3.0, help="training budget of every run")
    ap.add_argument("--epochs", type=int, help="instead of the time budget (smoke tests)")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--lr", type=float, default=RetrainOptions.lr,
                    help="fine-tune learning rate (default: retraining's; docs/bench/corrections.json ran at 6e-4)")
    ap.add_argument("--crop", type=int, default=384)
    ap.add_argument("--freeze-bn", action=argparse.BooleanOptionalAction, default=RetrainOptions.freeze_bn,
                    help="keep the start model's BatchNorm statistics (TrainConfig.freeze_bn; default: retraining's)")
    ap.add_argument("--rare-prob", type=float, default=TrainConfig.rare_prob,
                    help="share of crops centred on a rarity-sampled class (TrainConfig.rare_prob)")
    ap.add_argument("--freeze-encoder", action=argparse.BooleanOptionalAction, default=RetrainOptions.freeze_encoder,
                    help="train the decode head only (TrainConfig.freeze_encoder; default: retraining's)")
    ap.add_argument("--ema", type=float, default=TrainConfig.ema,
                    help="keep and export an exponential moving average of the weights (TrainConfig.ema; 0: off)")
    ap.add_argument("--strategies", nargs="+", choices=(*CHOSEN, "random"),
                    default=[*RANKED, "random"], help="which rankings to run")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--limit-val", type=int, help="only the first N test images (smoke tests)")
    ap.add_argument("--work-dir", help="keep each run's checkpoints and ONNX here (default: a temporary folder)")
    ap.add_argument("--combine", nargs="+", metavar="JSON",
                    help="train nothing: one summary (and --json / --plot) over the cells of these runs' JSONs "
                         "(the same comparison under disjoint --train-seeds)")
    ap.add_argument("--blend", type=float, nargs="+", default=[], metavar="K",
                    help="also test each fine-tuned model blended with the start, weights K * start + (1 - K) * "
                         "tuned (WiSE-FT), for each share K")
    ap.add_argument("--against", metavar="JSON",
                    help="pair every run with the same run (cell, strategy, seed, N) of another recipe's JSON over "
                         "the same cells: each recipe's gains and their difference, per share kept")
    ap.add_argument("--json")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    result = combine(args.combine) if args.combine else run(args)
    if args.against:
        result["against"] = against(result, args.against)
    print_table(result)
    save(result, args.json, args.plot, plot, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
