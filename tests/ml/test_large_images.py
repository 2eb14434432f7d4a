"""A 6000x4000 image goes through both size policies with bounded memory (measured in a fresh process)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = """
import json, resource, sys, numpy as np
from app.ml.segmenter import Segmenter
seg = Segmenter.from_path(sys.argv[1], threads=1, policy=sys.argv[2], tile_scale=0.25)
rng = np.random.default_rng(0)
img = np.ascontiguousarray(np.tile(rng.integers(0, 256, (200, 300, 3), dtype=np.uint8), (20, 20, 1)))  # 72 MB
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
out = seg.predict(img)
print(json.dumps({"shape": list(out.class_ids.shape), "conf_shape": list(out.confidence.shape),
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "base_mb": base / 1024}))
"""


@pytest.mark.parametrize("policy", ["downscale", "tile"])
def test_6000x4000_within_bounded_memory(tiny_model, policy):
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(tiny_model), policy], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    r = json.loads(out.stdout)
    assert r["shape"] == r["conf_shape"] == [4000, 6000]
    # input 72 MB + ids 24 MB + confidence 96 MB + a few float planes of 96 MB: far below 24 logit planes (2.3 GB)
    assert r["peak_mb"] - r["base_mb"] < 700, r
