"""Seconds per training step (forward, loss, backward, AdamW) of a segmentation network on this CPU.

Synthetic crops (the cost of a step does not depend on their content), the training loop's own tensors
(channels-last, bf16 autocast or fp32), after one warm-up step. Decides ``--threads`` and ``--fp32`` for a run:

    .venv/bin/python bench/train_step.py --threads 1 --steps 3 [--bf16] [--arch lite0-segformer]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from app.ml.architectures import build_model  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.risk.taxonomy import NUM_CLASSES  # noqa: E402
from app.training.train import _to_tensor  # noqa: E402


def step_seconds(arch: str, threads: int, bf16: bool, steps: int, batch: int, crop: int) -> list[float]:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build_model(arch, NUM_CLASSES, pretrained=False).to(memory_format=torch.channels_last).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    rng = np.random.default_rng(0)
    x = _to_tensor(rng.integers(0, 256, (batch, crop, crop, 3), dtype=np.uint8))
    y = torch.from_numpy(rng.integers(0, NUM_CLASSES, (batch, crop, crop))).long()
    times = []
    for _ in range(steps + 1):
        t0 = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(x)
        out = F.interpolate(out.float(), size=y.shape[-2:], mode="bilinear", align_corners=False)
        loss = F.cross_entropy(out, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return times[1:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", default="lite0-segformer")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--bf16", action="store_true")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--crop", type=int, default=384)
    a = ap.parse_args(argv)
    times = step_seconds(a.arch, a.threads, a.bf16, a.steps, a.batch, a.crop)
    print(json.dumps({"arch": a.arch, "threads": a.threads, "bf16": a.bf16, "batch": a.batch, "crop": a.crop,
                      "step_s": [round(t, 2) for t in times], "median_s": round(float(np.median(times)), 2),
                      "cpu": cpu_info()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
