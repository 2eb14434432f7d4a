"""Smoke test of bench/altitude.py on two val images: it runs, writes its JSON (led by the command that made it)
and plot, and tiles at altitude."""

from __future__ import annotations

import json
import shlex

from bench import altitude
from tests.conftest import SDD, need_shared


def test_altitude_bench_on_two_val_images(tmp_path):
    sdd = need_shared(SDD)
    out, png = tmp_path / "alt.json", tmp_path / "alt.png"
    assert altitude.main(["--data", str(sdd), "--limit", "2", "--k", "1", "2", "--mosaics", "2", "--threads", "2",
                       "--json", str(out), "--plot", str(png)]) == 0
    result = json.loads(out.read_text())
    assert next(iter(result)) == "command"  # rerunnable from the file: the script and every argument
    assert shlex.split(result["command"])[:5] == ["python", "bench/altitude.py", "--data", str(sdd), "--limit"]
    assert shlex.split(result["command"])[-1] == str(png)
    rows = {(r["k"], r["policy"]): r for r in result["rows"]}
    assert set(rows) == {(k, p) for k in (1, 2) for p in ("downscale", "scale-aware")}
    assert rows[(1, "downscale")]["images"] == 2 and rows[(1, "scale-aware")]["tiles_per_image"] == 1
    assert rows[(2, "scale-aware")]["tiles_per_image"] > 1 and rows[(2, "downscale")]["tiles_per_image"] == 1
    for r in rows.values():
        assert 0 <= r["class_miou"] <= 1 and 0 <= r["high_risk_called_safe"] <= 1
    assert result["cpu"]["int8_path"] and png.stat().st_size > 1000
