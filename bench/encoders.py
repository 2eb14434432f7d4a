"""The network's speed of models against the first one named, in the same process (issue 34: a larger encoder
must keep the default's network >= 20 img/s at 768x512 on 2 AVX2 cores).

Each model (an exported ONNX file with its card, float or int8) runs through ONNX Runtime as the server runs it
(``app.ml.backends.OnnxBackend``) on the same val image at 768x512 and 1500x1000, in ``--rounds`` rounds of
``--repeats`` runs of every model in turn (``bench.inference.speed_round``, so a busy moment of the machine falls
on all of them). Per model and size: images/s and CPU ms per image (median and range over the rounds), and the
ratio of its CPU time to the first model's taken within each round (far less disturbed by other jobs on a shared
machine than the wall clock). The JSON records the CPU.

    .venv/bin/python bench/encoders.py BASELINE.onnx OTHER.onnx [...] [--threads 2] [--rounds 5] [--repeats 3]
                                       [--image ../shared/data/sdd/images/000.jpg] [--json OUT]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.imaging import read_image  # noqa: E402
from app.ml.backends import OnnxBackend  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.ml.model_card import load_card  # noqa: E402
from bench.inference import SIZES, network_input, speed_round, spread  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="+", help="ONNX files; the first is the baseline")
    ap.add_argument("--image", default=str(Path(__file__).resolve().parent.parent.parent
                                           / "shared/data/sdd/images/000.jpg"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    image = read_image(args.image)
    names = [Path(m).stem for m in args.models]
    if len(set(names)) != len(names):
        ap.error("two models with the same file name")
    cards = {n: load_card(m, verify=False) for n, m in zip(names, args.models)}
    backends = {n: (OnnxBackend(m, args.threads), None) for n, m in zip(names, args.models)}
    inputs = {n: {f"{w}x{h}": network_input(image, cards[n], w, h) for w, h in SIZES} for n in names}
    speed_round(backends, inputs, 1)  # warm-up
    rounds = [speed_round(backends, inputs, args.repeats) for _ in range(args.rounds)]
    base = names[0]
    result = {"cpu": cpu_info(), "threads": args.threads,
              "image": Path(args.image).name, "rounds": args.rounds, "repeats": args.repeats, "models": {}}
    for n, path in zip(names, args.models):
        sizes = {}
        for size in inputs[n]:
            sizes[size] = {
                "img_per_s": spread([r[n][size]["img_per_s"] for r in rounds]),
                "cpu_ms": spread([r[n][size]["cpu_s"] * 1e3 for r in rounds]),
                "cpu_vs_baseline": spread([r[n][size]["cpu_s"] / r[base][size]["cpu_s"] for r in rounds])}
        result["models"][n] = {"file": str(path), "architecture": cards[n].architecture, "sizes": sizes}
        for size, s in sizes.items():
            print(f"{n} ({cards[n].architecture}) {size}: {s['img_per_s']['median']:.2f} img/s "
                  f"({s['img_per_s']['low']:.2f}-{s['img_per_s']['high']:.2f}), CPU {s['cpu_ms']['median']:.1f} ms, "
                  f"x{s['cpu_vs_baseline']['median']:.3f} the CPU time of {base} "
                  f"({s['cpu_vs_baseline']['low']:.3f}-{s['cpu_vs_baseline']['high']:.3f})")
    save(result, args.json, command=command_line("bench/encoders.py", argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
