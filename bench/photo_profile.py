"""Where the time of one photo goes, end to end: its JPEG bytes decoded, segmented by the default model and
encoded into what a prediction job stores (:func:`bench.inference.end_to_end`'s path), per stage.

For each ``--threads`` count, in ``--rounds`` rounds of ``--repeats`` photos: the wall time and the CPU time
(``time.process_time``: this process's threads together, far less disturbed than the wall clock by other jobs
on a shared machine) of each stage, by timing the stage's own functions where they are called: decoding
(``decode_image``), the network (``backend.run``), upsampling + softmax + argmax (``upsample_argmax``), the
low-resolution softmax and domain check, the class-id and confidence PNGs, the probabilities' npz and the class
shares; "other" is the rest (scale plan, resizing and normalising the input, the temperature). Then a cProfile of
the same loop (CPU time) with its top functions, and each stored PNG on its own (``png``: the class-id and the
confidence PNG's CPU ms and bytes). Medians over the rounds, with the lowest and highest.

    .venv/bin/python bench/photo_profile.py [--model M.onnx] [--image PHOTO.jpg] [--threads 1 2] [--rounds 5]
                                            [--repeats 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import statistics
import sys
import time
from contextlib import contextmanager
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import cv2  # noqa: E402

import app.ml.segmenter as segmenter_module  # noqa: E402
import app.services.predictions as predictions_module  # noqa: E402
from app.imaging import decode_image  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.ml.segmenter import Segmenter  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.prediction import plan_for  # noqa: E402
from app.risk.render import encode_png, quantize_confidence  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402

STAGES = {  # stage: (module, function name) timed where the pipeline calls it
    "upsample+softmax+argmax": (segmenter_module, "upsample_argmax"),
    "softmax (1/4 resolution)": (segmenter_module, "softmax"),
    "domain check": (segmenter_module, "check_domain"),
    "png encode": (predictions_module, "encode_png"),
    "confidence quantise": (predictions_module, "quantize_confidence"),
    "probs npz": (predictions_module, "encode_probs"),
    "class shares": (predictions_module, "class_shares"),
}


class Clock:
    """Wall and CPU seconds spent per stage."""

    def __init__(self):
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}

    def wrap(self, name: str, fn):
        def timed(*args, **kwargs):
            w, c = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - w
                self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - c
        return timed


@contextmanager
def instrumented(segmenter: Segmenter, clock: Clock):
    """The stages' functions (and the backend's ``run``) timed into ``clock`` while inside."""
    saved = [(module, name, getattr(module, name)) for module, name in STAGES.values()]
    for stage, (module, name) in STAGES.items():
        setattr(module, name, clock.wrap(stage, getattr(module, name)))
    segmenter.backend.run = clock.wrap("network", type(segmenter.backend).run.__get__(segmenter.backend))
    try:
        yield
    finally:
        for module, name, fn in saved:
            setattr(module, name, fn)
        del segmenter.backend.run


def photo(segmenter: Segmenter, data: bytes, clock: Clock | None = None) -> None:
    """One photo from its bytes to the stored outputs (the prediction job's functions)."""
    rgb = clock.wrap("decode", decode_image)(data, "photo.jpg") if clock else decode_image(data, "photo.jpg")
    out = segmenter.predict(rgb, plan_for(segmenter, rgb.shape[1], rgb.shape[0], None))
    predictions_module.encode_outputs(out)


def pngs(segmenter: Segmenter, data: bytes, repeats: int) -> dict:
    """The class-id and the confidence PNG of the photo, each encoded as encode_outputs does: CPU ms (median of
    ``repeats``) and bytes."""
    rgb = decode_image(data, "photo.jpg")
    out = segmenter.predict(rgb, plan_for(segmenter, rgb.shape[1], rgb.shape[0], None))
    result = {}
    for name, plane in (("class ids", out.class_ids), ("confidence", quantize_confidence(out.confidence))):
        times = []
        for _ in range(repeats):
            c = time.process_time()
            png = encode_png(plane, 6)
            times.append((time.process_time() - c) * 1e3)
        result[name] = {"cpu_ms": statistics.median(times), "bytes": len(png)}
    return result


def one_count(model: Path, data: bytes, threads: int, rounds: int, repeats: int) -> dict:
    cv2.setNumThreads(threads)
    seg = Segmenter.from_path(model, threads=threads)
    photo(seg, data)
    per_round = []
    for _ in range(rounds):
        clock = Clock()
        with instrumented(seg, clock):
            w, c = time.perf_counter(), time.process_time()
            for _ in range(repeats):
                photo(seg, data, clock)
            wall, cpu = time.perf_counter() - w, time.process_time() - c
        clock.wall["other"] = wall - sum(clock.wall.values())
        clock.cpu["other"] = cpu - sum(clock.cpu.values())
        per_round.append({"img_per_s": repeats / wall, "wall_ms": wall / repeats * 1e3, "cpu_ms": cpu / repeats * 1e3,
                          "network_share_wall": clock.wall["network"] / wall,
                          "network_share_cpu": clock.cpu["network"] / cpu,
                          "stages_wall_ms": {k: v / repeats * 1e3 for k, v in clock.wall.items()},
                          "stages_cpu_ms": {k: v / repeats * 1e3 for k, v in clock.cpu.items()}})
    profile = cProfile.Profile(time.process_time)
    profile.enable()
    for _ in range(repeats):
        photo(seg, data)
    profile.disable()
    stats = pstats.Stats(profile)
    top = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:15]
    return {"threads": threads, **{k: summary([r[k] for r in per_round]) for k in per_round[0]
                                   if not k.startswith("stages")},
            **{key: {s: summary([r[key][s] for r in per_round]) for s in per_round[0][key]}
               for key in ("stages_wall_ms", "stages_cpu_ms")},
            "png": pngs(seg, data, max(5, repeats)),
            "cprofile_top_cpu_ms": [{"function": f"{Path(f).name}:{line}({name})", "calls": calls // repeats,
                                     "tottime_ms": tt / repeats * 1e3, "cumtime_ms": ct / repeats * 1e3}
                                    for (f, line, name), (_, calls, tt, ct, _) in top]}


def summary(values: list[float]) -> dict:
    return {"median": statistics.median(values), "low": min(values), "high": max(values)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    ap.add_argument("--image", default=str(Path(__file__).resolve().parent.parent.parent
                                           / "shared/data/sdd/images/000.jpg"))
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    model = resolve_model(args.model)
    data = Path(args.image).read_bytes()
    out = {"cpu": cpu_info(), "model": model.name, "image": Path(args.image).name, "rounds": args.rounds,
           "repeats": args.repeats, "by_threads": [one_count(model, data, t, args.rounds, args.repeats)
                                                   for t in args.threads]}
    for r in out["by_threads"]:
        print(json.dumps({"threads": r["threads"], "img_per_s": round(r["img_per_s"]["median"], 2),
                          "network_share_wall": round(r["network_share_wall"]["median"], 3),
                          "network_share_cpu": round(r["network_share_cpu"]["median"], 3),
                          "stages_cpu_ms": {k: round(v["median"], 1) for k, v in r["stages_cpu_ms"].items()}}))
    save(out, args.json, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
