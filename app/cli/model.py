"""Making and shipping a model: ``train``, ``export``, ``calibrate``, ``quantize``, ``retrain``.

torch and the training code are imported inside the handlers that need them (the ``[train]`` extra), so the
rest of the command line runs without them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.cli.common import DATA_DIR, CommandError, CommandGroup, db_session, opt, print_error, progress, read_json
from app.ml.model_card import ARCHITECTURES, LITE_ARCHITECTURES
from app.services.retraining import BASE_PER_EPOCH, KEEP_START

commands = CommandGroup()


@commands.command(
    "train", "train a segmentation model (needs the [train] extra)",
    opt("--data", default="../shared/data/sdd", help="SDD root with images/, labels/, train.txt, val.txt"),
    opt("--train-split"),
    opt("--val-split"),
    opt("--out", default="runs/train", help="checkpoints, log and summary go here"),
    opt("--arch", default="lite0-segformer", choices=ARCHITECTURES),
    opt("--pretrained", help="local HF SegFormer checkpoint directory (mit-* only)"),
    opt("--width", type=int, default=768, help="working width of a whole landscape image"),
    opt("--height", type=int, default=512),
    opt("--crop", type=int, default=384),
    opt("--batch", type=int, default=8),
    opt("--lr", type=float, default=6e-4),
    opt("--warmup-iters", type=int, default=50, help="iterations of linear learning-rate warm-up"),
    opt("--epochs", type=int),
    opt("--max-minutes", type=float, default=60.0),
    opt("--threads", type=int),
    opt("--fp32", action="store_true", help="disable bf16 autocast"),
    opt("--seed", type=int, default=0),
    opt("--resume", action="store_true", help="continue from OUT/last.pt"),
    opt("--limit-train", type=int),
    opt("--limit-val", type=int),
    opt("--dice-weight", type=float, default=0.5),
    opt("--rare-prob", type=float, default=0.6, help="share of crops centred on rare classes"),
    opt("--class-weight-power", type=float, default=0.5,
        help="loss weights (median freq / freq) ** P; 0 gives plain cross-entropy"),
    opt("--mosaic-prob", type=float, default=0.0,
        help="share of crops from k x k mosaics of images shrunk by k (altitude augmentation)"),
    opt("--init-from", help="start from an exported ONNX model's weights (its card's arch must match --arch, or "
                            "be a shallower Lite, deepened into it)"),
    opt("--ema", type=float, default=0.0,
        help="validate and keep an exponential moving average of the weights with this decay per iteration "
             "(e.g. 0.995); 0: off"),
    opt("--soft-targets", help="distil: a soft-target cache (python -m app.training.distill) of every train image"),
    opt("--kd-weight", type=float, default=1.0, help="weight of the distillation loss (with --soft-targets)"),
    opt("--kd-temperature", type=float, default=1.0, help="temperature of the distillation KL divergence"),
    opt("--negative-prob", type=float, default=0.0,
        help="share of mosaic crops centred on trees, roofs and vegetation (hard negatives for people)"),
    opt("--neon-negatives", type=float, default=0.0,
        help="share of samples that are NEON tree-crown crops of the deepforest wheel, trained as 'no person here'"),
    opt("--neon-weight", type=float, default=1.0, help="weight of the NEON crops' no-person loss"),
    opt("--neon-images", nargs="+", help="the NEON images to train on (default: all; hold some out to evaluate)"),
)
def cmd_train(args) -> int:
    from app.training.train import TrainConfig, train

    cfg = TrainConfig(
        data_root=args.data, train_split=args.train_split, val_split=args.val_split, out_dir=args.out,
        arch=args.arch, pretrained=args.pretrained if args.pretrained else args.arch in LITE_ARCHITECTURES,
        input_w=args.width, input_h=args.height, crop=args.crop, batch=args.batch, lr=args.lr,
        warmup_iters=args.warmup_iters, epochs=args.epochs, max_minutes=args.max_minutes, threads=args.threads,
        bf16=not args.fp32, seed=args.seed, resume=args.resume, limit_train=args.limit_train, limit_val=args.limit_val,
        dice_weight=args.dice_weight, rare_prob=args.rare_prob, class_weight_power=args.class_weight_power,
        mosaic_prob=args.mosaic_prob, init_from=args.init_from, ema=args.ema, soft_targets=args.soft_targets,
        kd_weight=args.kd_weight, kd_temperature=args.kd_temperature, negative_prob=args.negative_prob,
        neon_negatives=args.neon_negatives, neon_weight=args.neon_weight, neon_images=args.neon_images,
    )
    result = train(cfg)
    best = result["best"] or {}
    print(json.dumps({"epochs": result["epochs"], "minutes": result["minutes"],
                      "best_class_miou": best.get("classes", {}).get("miou"),
                      "best_risk_miou": best.get("risk", {}).get("miou"), "out": args.out}))
    return 0


@commands.command(
    "export", "checkpoint -> ONNX + model card, with a torch/ORT parity check",
    opt("checkpoint"),
    opt("--out", required=True, help="ONNX file to write (the card goes beside it)"),
    opt("--name", default="groundrisk-lite0"),
    opt("--version", default="1"),
    opt("--sample", nargs="*", help="images for the parity check"),
    opt("--metrics", help="metrics JSON (from evaluate) to put in the card"),
    opt("--gsd-estimate", help="SDD ground-scale estimate JSON (python -m app.training.sdd_scale) for the "
                               "card's gsd section (docs/model/sdd_gsd.json)"),
)
def cmd_export(args) -> int:
    from app.imaging import read_image
    from app.training.export import export_checkpoint

    samples = [read_image(p) for p in args.sample] if args.sample else []
    metrics = read_json(args.metrics) if args.metrics else None
    gsd = read_json(args.gsd_estimate) if args.gsd_estimate else None
    card, check = export_checkpoint(args.checkpoint, args.out, args.name, args.version, samples, metrics, gsd)
    print(json.dumps({"onnx": str(args.out), "sha256": card.sha256, "parity": check}))
    if samples and check["argmax_agreement"] < 0.999:
        print_error(f"ONNX Runtime and torch disagree on {1 - check['argmax_agreement']:.2%} of pixels")
        return 1
    return 0


@commands.command(
    "calibrate", "fit the confidence temperature on val and store it in the model card",
    opt("model", help="ONNX model with its card (the card is rewritten with a calibration section)"),
    opt("--data", default="../shared/data/sdd", help="SDD root with images/, labels/ and the split"),
    opt("--split", default="val.txt"),
    opt("--pixels", type=int, default=20000, help="random labelled pixels per image"),
    opt("--threads", type=int),
    opt("--plot", help="write the reliability diagram (PNG) here"),
)
def cmd_calibrate(args) -> int:
    from app.config import Settings
    from app.evaluation import calibrate, find_pairs
    from app.ml.model_card import load_card, write_card_section
    from app.ml.segmenter import Segmenter
    from app.risk.plots import plot_reliability

    data = Path(args.data)
    split = data / args.split
    if not split.is_file():
        raise CommandError(f"{split}: no split to calibrate on")
    pairs = find_pairs(data / "images", data / "labels", split.read_text().split())
    if not pairs:
        raise CommandError(f"no labelled images of {split} under {data}")
    segmenter = Segmenter.from_path(args.model, threads=Settings.from_env(threads=args.threads).threads)
    result = calibrate(pairs, segmenter, args.pixels, on_progress=progress)
    result["split"] = split.name
    write_card_section(args.model, "calibration", result)
    card = load_card(args.model)
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_reliability({"ece": result["ece_before"], "bins": result["bins_before"]},
                         {"ece": result["ece_after"], "bins": result["bins_after"]}, args.plot,
                         f"{card.name}: {result['pixels']} {split.name} pixels, T = {result['temperature']:g}")
    print(json.dumps({k: result[k] for k in ("temperature", "ece_before", "ece_after", "pixels")}))
    return 0


@commands.command(
    "quantize", "static int8 (QDQ, per-channel) copy of an exported model, for speed",
    opt("model", help="float ONNX model with its card"),
    opt("--out", required=True, help="ONNX file to write, next to the float model (its card names it)"),
    opt("--data", default="../shared/data/sdd", help="SDD root: calibrates on the first train.txt images"),
    opt("--calibration", type=int, default=16, help="number of calibration images"),
    opt("--metrics", help="the quantised model's own metrics JSON (from evaluate) for its card"),
)
def cmd_quantize(args) -> int:
    from app.imaging import read_image
    from app.ml.model_card import load_card
    from app.training.quantize import quantize_int8

    if Path(args.out).resolve().parent != Path(args.model).resolve().parent:
        raise CommandError(f"--out must be in {Path(args.model).parent}: the int8 card names the float model beside it")
    data = Path(args.data)
    split = data / "train.txt"
    if not split.is_file():
        raise CommandError(f"{split}: no train split to calibrate on")
    stems = split.read_text().split()[: args.calibration]
    images = [read_image(data / "images" / f"{s}.jpg") for s in stems]
    metrics = read_json(args.metrics) if args.metrics else None
    out = quantize_int8(args.model, args.out, images, metrics)
    print(json.dumps({"onnx": str(out), "sha256": load_card(out).sha256, "calibration_images": len(images)}))
    return 0


def _count_or_all(value: str) -> int | None:
    """``--base-per-epoch``: a count, or ``all`` (None)."""
    if value == "all":
        return None
    try:
        return int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is neither a count nor all") from None


@commands.command(
    "retrain", "fine-tune the active model on accepted labels; register a new version",
    opt("--out", default="runs/retrain", help="corrections, checkpoints, the ONNX model go here"),
    opt("--data", default="../shared/data/sdd", help="base SDD set (used when its split files exist)"),
    opt("--flight", type=int, help="only this flight's accepted labels"),
    opt("--epochs", type=int, default=2),
    opt("--max-minutes", type=float, default=30.0),
    opt("--width", type=int, help="working width (default: the active model's)"),
    opt("--height", type=int),
    opt("--crop", type=int, default=384),
    opt("--batch", type=int, default=4),
    opt("--limit-base", type=int, help="only the first N base train/val images"),
    opt("--holdout", type=float, default=0.2,
        help="share of the accepted labels kept out of training to compare old and new on (0: none)"),
    opt("--keep-start", type=float, default=KEEP_START,
        help="share of the active model's weights blended into the fine-tuned one (0: the fine-tuned weights)"),
    opt("--base-per-epoch", type=_count_or_all, default=BASE_PER_EPOCH, metavar="M|all",
        help="an epoch is the corrections plus M base images' worth of crops drawn from the whole base set "
             "(all: every base image in every epoch)"),
    opt("--threads", type=int),
    opt("--activate", action="store_true", help="make the new version active (even when worse on held-out labels)"),
    opt("--actor", default="cli", help="name recorded in the audit trail"),
    DATA_DIR,
)
def cmd_retrain(args) -> int:
    from app.services import model_versions
    from app.services.predictions import ModelHandle
    from app.services.retraining import RetrainOptions, format_comparison, retrain
    from app.storage import Storage

    with db_session(args) as (session, settings):
        model_versions.sync(session, ModelHandle.load(settings))
        opts = RetrainOptions(out_dir=Path(args.out), data_root=args.data, epochs=args.epochs,
                              max_minutes=args.max_minutes, input_w=args.width, input_h=args.height, crop=args.crop,
                              batch=args.batch, limit_base=args.limit_base, threads=args.threads or settings.threads,
                              flight_id=args.flight,
                              holdout=args.holdout, keep_start=args.keep_start,
                              base_per_epoch=args.base_per_epoch)
        result = retrain(session, Storage(settings.files_dir), opts, actor=args.actor)
        if args.activate:
            model_versions.activate(session, ModelHandle(None, ""), result["model_version"], actor=args.actor)
    print(format_comparison(result["metrics"]), file=sys.stderr)
    if args.activate and result["metrics"]["verdict"]["status"] != "better":
        print(f"warning: activated although it is not shown better on unseen images "
              f"({result['metrics']['verdict']['reason']})", file=sys.stderr)
    print(json.dumps({k: result[k] for k in ("model_version", "onnx", "sha256")} | {"activated": args.activate}))
    return 0
