"""Inference speed and accuracy of each runtime variant, as ratios against eager torch in the same run.

Variants: eager torch fp32 (the baseline a user would write: SegFormer's own decode head), torch bf16
autocast (only where the CPU has native bf16; elsewhere it is emulated, far slower, and skipped), ONNX
Runtime fp32 (the exported graph with the factorized head, full graph optimisation, tuned threads) and
ONNX Runtime static int8 (QDQ, per-channel, calibrated on training images: the shipped default's own
file when the default is quantised, else quantised here). For each: images/s of the network at 768x512
and 1500x1000 and the class/risk mIoU on the validation split. The variants are timed in ``--rounds`` rounds
within this one process, each round running every variant once in turn, ``--repeats`` times at each size, so a
busy moment of the machine falls on all of them: each ratio against eager torch is taken within its round, from
the wall clock and from the CPU time (``time.process_time``: far less disturbed by other jobs on a shared
machine, and with one thread the same ratio on a quiet one), and the median and the spread (lowest, highest) over
the rounds are given. Also: one photo end to end (:func:`end_to_end`: the val image's JPEG
bytes decoded, segmented by the default model and encoded into what a prediction stores) with the network's
share of it, in the same rounds; the pre/post-processing profile of one image at 1500x1000 and at the working
size 768x512; and the end-to-end time and peak memory of a tiled 6000x4000 image (in a subprocess, so its peak
is its own). The JSON records the CPU (``cpu``).

    .venv/bin/python bench/inference.py [--model M.onnx] [--data ../shared/data/sdd] [--rounds 5] [--repeats 3]
                                        [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.evaluation import evaluate, find_pairs, report  # noqa: E402
from app.imaging import read_image  # noqa: E402
from app.ml.backends import OnnxBackend, TorchBackend  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.ml.model_card import float_weights_file, load_card  # noqa: E402
from app.ml.processing import normalize, pad_to_stride, resize_image  # noqa: E402
from app.ml.segmenter import Segmenter, upsample_argmax  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.risk.maps import risk_map  # noqa: E402
from app.risk.render import colorize_levels, encode_png  # noqa: E402
from app.risk.tables import default_table  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402
from bench.photo_profile import Clock, instrumented, photo  # noqa: E402

SIZES = ((768, 512), (1500, 1000))


def network_input(image: np.ndarray, card, width: int, height: int) -> np.ndarray:
    """The (1, 3, h, w) network input of ``image`` at (width, height)."""
    x, _ = pad_to_stride(normalize(resize_image(image, width, height), card.mean_array, card.std_array))
    return x[None]


def timed_run(backend, x: np.ndarray) -> tuple[float, float]:
    """Wall and CPU seconds (this process's threads together) of one ``backend.run``."""
    w, c = time.perf_counter(), time.process_time()
    backend.run(x)
    return time.perf_counter() - w, time.process_time() - c


def speed_round(backends: dict, inputs: dict, repeats: int) -> dict:
    """One round: at each size, ``repeats`` times one network run of every variant in turn (so the variants
    share every moment of the machine's load); per variant and size the images/s and the CPU seconds per image."""
    wall = {name: dict.fromkeys(inputs[name], 0.0) for name in backends}
    cpu = {name: dict.fromkeys(inputs[name], 0.0) for name in backends}
    for size in next(iter(inputs.values())):
        for _ in range(repeats):
            for name, (backend, _) in backends.items():
                dw, dc = timed_run(backend, inputs[name][size])
                wall[name][size] += dw
                cpu[name][size] += dc
    return {name: {size: {"img_per_s": repeats / wall[name][size], "cpu_s": cpu[name][size] / repeats}
                   for size in wall[name]} for name in backends}


def end_to_end(segmenter: Segmenter, data: bytes, repeats: int) -> dict:
    """One photo from its file's bytes to what a prediction job stores (:func:`bench.photo_profile.photo`: decode,
    scale plan without a ground scale, segmentation, the mask and confidence PNGs and the probabilities' npz,
    the class shares, without the database and the file writes): images/s and the network's share of the time
    (its ``backend.run`` calls, timed around each)."""
    photo(segmenter, data)
    clock = Clock()
    with instrumented(segmenter, clock):
        t0 = time.perf_counter()
        for _ in range(repeats):
            photo(segmenter, data)
        total = time.perf_counter() - t0
    network = clock.wall["network"]
    return {"img_per_s": repeats / total, "ms": total / repeats * 1e3, "network_ms": network / repeats * 1e3,
            "network_share": network / total}


def spread(values: list[float]) -> dict:
    """Median and range of one figure over the rounds."""
    return {"median": statistics.median(values), "low": min(values), "high": max(values), "rounds": values}


def profile_processing(image: np.ndarray, segmenter: Segmenter, repeats: int = 3) -> dict:
    """Milliseconds of each pre/post-processing step for one image at its own resolution."""
    card = segmenter.card
    h, w = image.shape[:2]
    steps = {}

    def clock(name, fn):
        fn()
        t0 = time.perf_counter()
        for _ in range(repeats):
            out = fn()
        steps[name] = (time.perf_counter() - t0) / repeats * 1e3
        return out

    small = clock("resize", lambda: resize_image(image, card.input_width, card.input_height))
    x = clock("normalise+pad", lambda: pad_to_stride(normalize(small, card.mean_array, card.std_array))[0])
    logits = clock("network", lambda: segmenter.backend.run(x[None]))
    ids, conf = clock("upsample+softmax+argmax", lambda: upsample_argmax(logits, w, h))
    table = default_table()
    risk = clock("risk lookup", lambda: risk_map(ids, table))
    rgb = clock("colourise", lambda: colorize_levels(risk))
    clock("png encode (risk colour)", lambda: encode_png(rgb))
    total = sum(steps.values())
    return {"ms": {k: round(v, 1) for k, v in steps.items()}, "network_share": steps["network"] / total}


def big_image_run(model: Path, threads: int, policy: str, tile_scale: float) -> dict:
    """End-to-end 6000x4000 in a fresh process: seconds and peak RSS above the loaded-model baseline (MB).

    Peak is the child's own VmHWM (``ru_maxrss`` would carry the parent's peak across exec).
    """
    code = f"""
import json, time, numpy as np
from app.ml.segmenter import Segmenter
seg = Segmenter.from_path({str(model)!r}, threads={threads}, policy={policy!r}, tile_scale={tile_scale})
rng = np.random.default_rng(0)
img = np.ascontiguousarray(np.tile(rng.integers(0, 256, (200, 300, 3), dtype=np.uint8), (20, 20, 1)))
def hwm():
    return int(next(l for l in open("/proc/self/status") if l.startswith("VmHWM")).split()[1]) / 1024
base = hwm()
t0 = time.perf_counter(); seg.predict(img); dt = time.perf_counter() - t0
peak = hwm()
print(json.dumps({{"seconds": dt, "peak_rss_mb": peak, "baseline_rss_mb": base}}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parent.parent)
    return {"size": "6000x4000", "policy": policy, "tile_scale": tile_scale, **json.loads(out.stdout)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    ap.add_argument("--data", default=str(Path(__file__).resolve().parent.parent.parent / "shared/data/sdd"))
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--repeats", type=int, default=3, help="runs per variant and size in each round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--val-limit", type=int, default=40)
    ap.add_argument("--calibration", type=int, default=16, help="training images for int8 calibration")
    ap.add_argument("--json")
    args = ap.parse_args(argv)

    model = resolve_model(args.model)  # the default variant: the shipped model unless --model
    float_model = float_weights_file(model)
    card = load_card(float_model)
    data = Path(args.data)
    val_stems = (data / "val.txt").read_text().split()[: args.val_limit]
    pairs = find_pairs(data / "images", data / "labels", val_stems)
    sample = read_image(pairs[0][0])
    tmp = Path(tempfile.mkdtemp())

    from app.training.quantize import quantize_int8

    if float_model != model:  # a quantised default: measure that very file against its float source
        int8_path = model
    else:
        train_stems = (data / "train.txt").read_text().split()[: args.calibration]
        calib = [read_image(data / "images" / f"{s}.jpg") for s in train_stems]
        int8_path = quantize_int8(model, tmp / "int8.onnx", calib)

    def torch_backend(bf16: bool):
        return TorchBackend(float_model, card.architecture, len(card.classes), args.threads, bf16=bf16)

    cpu = cpu_info()
    variants = {
        "torch-eager-fp32": (lambda: torch_backend(False), card),
        "torch-bf16": (lambda: torch_backend(True), card),
        "onnxruntime-fp32": (lambda: OnnxBackend(float_model, args.threads), card),
        "onnxruntime-int8-qdq": (lambda: OnnxBackend(int8_path, args.threads), load_card(int8_path)),
    }
    skipped = {}
    if not cpu["bf16_native"]:  # emulated bf16 autocast is many times slower than fp32 (did not finish in 20 min)
        skipped["torch-bf16"] = "this CPU has no native bf16 (avx512_bf16/amx_bf16): autocast would be emulated"
        del variants["torch-bf16"]
    backends = {name: (make(), vcard) for name, (make, vcard) in variants.items()}
    default_card = load_card(model)
    default_segmenter = Segmenter(OnnxBackend(model, args.threads), default_card)
    photo = pairs[0][0].read_bytes()
    keys = [f"{w}x{h}" for w, h in SIZES]
    inputs = {name: {k: network_input(sample, vcard, w, h) for (w, h), k in zip(SIZES, keys)}
              for name, (_, vcard) in backends.items()}
    for name, (backend, _) in backends.items():  # warm-up
        for x in inputs[name].values():
            backend.run(x)
    speed = {name: {k: [] for k in keys} for name in backends}
    ratio = {name: {k: [] for k in keys} for name in backends}
    cpu_ratio = {name: {k: [] for k in keys} for name in backends}
    photo_rounds = []
    for r in range(args.rounds):
        got = speed_round(backends, inputs, args.repeats)
        for name in backends:
            for k in keys:
                speed[name][k].append(got[name][k]["img_per_s"])
                ratio[name][k].append(got[name][k]["img_per_s"] / got["torch-eager-fp32"][k]["img_per_s"])
                cpu_ratio[name][k].append(got["torch-eager-fp32"][k]["cpu_s"] / got[name][k]["cpu_s"])
        photo_rounds.append(end_to_end(default_segmenter, photo, args.repeats))
        print(json.dumps({"round": r, **{n: {k: round(v[-1], 2) for k, v in sp.items()} for n, sp in speed.items()},
                          "photo": {k: round(v, 3) for k, v in photo_rounds[-1].items()}}), flush=True)
    results = []
    for name, (backend, vcard) in backends.items():
        row = {"name": name}
        for k in keys:
            row[f"img_per_s_{k}"] = statistics.median(speed[name][k])
            row[f"img_per_s_{k}_spread"] = spread(speed[name][k])
            row[f"speedup_vs_eager_{k}"] = statistics.median(ratio[name][k])
            row[f"speedup_vs_eager_{k}_spread"] = spread(ratio[name][k])
            row[f"cpu_speedup_vs_eager_{k}_spread"] = spread(cpu_ratio[name][k])
        state = evaluate(pairs, Segmenter(backend, vcard))
        metrics = report(state, default_table(), Segmenter(backend, vcard))
        row["class_miou"], row["risk_miou"] = metrics["classes"]["miou"], metrics["risk"]["miou"]
        results.append(row)
        print(json.dumps({k: v for k, v in row.items() if not k.endswith("_spread")}), flush=True)

    by = {r["name"]: r for r in results}
    fp32 = by["onnxruntime-fp32"]
    int8 = by["onnxruntime-int8-qdq"]
    # int8 may be the default only within 0.5 class-mIoU points of fp32 (reported below)
    default = int8 if int8_path == model else fp32
    out = {
        "model": {"name": default_card.name, "sha256": default_card.sha256, "float_source": card.name},
        "threads": args.threads,
        "cpu": cpu,
        "skipped": skipped,
        "val_images": len(pairs),
        "default_variant": default["name"],
        "default_img_per_s": default["img_per_s_768x512"],
        "speedup_vs_eager_torch": default["speedup_vs_eager_768x512"],
        "speedup_vs_eager_torch_spread": default["speedup_vs_eager_768x512_spread"],
        "cpu_speedup_vs_eager_torch_spread": default["cpu_speedup_vs_eager_768x512_spread"],
        "rounds": args.rounds,
        "photo_1500x1000_end_to_end": {k: spread([p[k] for p in photo_rounds]) for k in photo_rounds[0]},
        "int8_within_half_point_of_fp32": int8["class_miou"] >= fp32["class_miou"] - 0.005,
        "variants": results,
        "processing_1500x1000": profile_processing(sample, default_segmenter),
        "processing_768x512": profile_processing(resize_image(sample, 768, 512), default_segmenter),
        "big_image": [big_image_run(model, args.threads, "downscale", 1.0),
                      big_image_run(model, args.threads, "tile", 0.512)],
    }
    print(json.dumps({k: v for k, v in out.items() if k != "variants"}, indent=1))
    save(out, args.json, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
