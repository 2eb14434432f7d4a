"""Landing zones through the CLI: predict JSON (image coordinates, discs free of level >= k in the written
risk PNG, metric radius from altitude/camera flags), zones drawn on the overlay, and evaluate's zone check."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from app.risk.tables import default_table


def _jpeg(path: Path, img: np.ndarray) -> Path:
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def _disc(shape, x, y, r):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return (xx - x) ** 2 + (yy - y) ** 2 <= r * r


def _free_table(tmp_path: Path) -> Path:
    """The default table with grass (3) made level 0, so the tiny model's maps have room for zones."""
    t = default_table().to_dict()
    for e in t["entries"]:
        if e["name"] in ("grass", "paved-area"):
            e["level"] = 0
    path = tmp_path / "t.json"
    path.write_text(json.dumps({**t, "name": "zones-test", "version": 2}))
    return path


@pytest.mark.parametrize("k", [2, 4])
def test_predict_landing_zones_in_image_coordinates(tmp_path, tiny_model, rgb_image, k):
    img = _jpeg(tmp_path / "a.jpg", rgb_image)
    out = tmp_path / "out"
    rc = main(["predict", str(img), "--out", str(out), "--model", str(tiny_model), "--rule", "argmax", "--risk-table",
               str(_free_table(tmp_path)), "--zone-level", str(k), "--zone-radius-px", "6"])
    assert rc == 0
    info = json.loads((out / "a.json").read_text())
    zones, search = info["landing_zones"], info["landing_zone_search"]
    assert search["max_level"] == k and search["radius_px"] == 6 and search["scale"] is None
    assert zones, "the test table leaves free ground: zones expected"
    risk = cv2.imread(str(out / "a.risk.png"), cv2.IMREAD_UNCHANGED)
    h, w = risk.shape
    assert (h, w) == rgb_image.shape[:2]
    scores = [z["score"] for z in zones]
    assert scores == sorted(scores)  # best first
    for z in zones:
        assert list(z) == ["x", "y", "radius_px", "radius_m", "score", "reasons"]
        assert 0 <= z["x"] < w and 0 <= z["y"] < h and z["radius_m"] is None
        inside = risk[_disc(risk.shape, z["x"], z["y"], z["radius_px"])]
        assert inside.size and not (inside >= k).any()
    overlay = cv2.imread(str(out / "a.overlay.jpg"))
    assert overlay.shape[:2] == (h, w)


def test_metric_radius_from_altitude_and_camera(tmp_path, tiny_model, rgb_image, capsys):
    img = _jpeg(tmp_path / "a.jpg", rgb_image)  # 300 px wide, no EXIF
    out = tmp_path / "out"
    # GSD = 30 m * 13.2 mm / (8.8 mm * 300 px) = 0.15 m/px, so 0.9 m = 6 px
    rc = main(["predict", str(img), "--out", str(out), "--model", str(tiny_model), "--rule", "argmax", "--risk-table",
               str(_free_table(tmp_path)), "--zone-radius-m", "0.9", "--altitude-m", "30", "--focal-mm", "8.8",
               "--sensor-width-mm", "13.2"])
    assert rc == 0
    info = json.loads((out / "a.json").read_text())
    s = info["landing_zone_search"]
    assert s["scale"]["metres_per_pixel"] == pytest.approx(0.15) and s["scale"]["source"] == "flight"
    assert s["radius_px"] == pytest.approx(6) and s["radius_m"] == pytest.approx(0.9)
    assert s["buffers_m"]["5"] == pytest.approx(4 * 0.9)  # default buffers scale with the radius
    for z in info["landing_zones"]:
        assert z["radius_m"] == pytest.approx(0.9) and z["radius_px"] == pytest.approx(6)
        for r in z["reasons"]:
            if r["kind"] == "hazard":
                assert r["distance_m"] == pytest.approx(r["distance_px"] * 0.15, abs=0.02)
    # metres without any scale: a one-line error naming the file, the other outputs still written
    rc = main(["predict", str(img), "--out", str(tmp_path / "o2"), "--model", str(tiny_model),
               "--zone-radius-m", "0.9"])
    assert rc == 2 and "ground scale" in capsys.readouterr().err
    assert json.loads((tmp_path / "o2" / "a.json").read_text())["landing_zones"] == []


def test_zones_are_drawn_on_the_overlay(tmp_path, tiny_model, rgb_image):
    img = _jpeg(tmp_path / "a.jpg", rgb_image)
    args = [str(img), "--model", str(tiny_model), "--rule", "argmax", "--risk-table", str(_free_table(tmp_path)),
            "--zone-radius-px", "8"]
    assert main(["predict", *args, "--out", str(tmp_path / "z")]) == 0
    assert main(["predict", *args, "--out", str(tmp_path / "n"), "--zone-top", "0"]) == 0
    a = cv2.imread(str(tmp_path / "z" / "a.overlay.jpg")).astype(int)
    b = cv2.imread(str(tmp_path / "n" / "a.overlay.jpg")).astype(int)
    z = json.loads((tmp_path / "z" / "a.json").read_text())["landing_zones"][0]
    ring = _disc(a.shape[:2], z["x"], z["y"], z["radius_px"] + 1.5) & ~_disc(a.shape[:2], z["x"], z["y"],
                                                                             z["radius_px"] - 1.5)
    assert np.abs(a - b)[ring].mean() > 20  # the circle is there
    assert np.abs(a - b)[~_disc(a.shape[:2], z["x"], z["y"], 40)].mean() < 3  # elsewhere the same overlay


def test_evaluate_reports_landing_zone_hits(tmp_path, tiny_model, rgb_image):
    images, labels = tmp_path / "images", tmp_path / "labels"
    images.mkdir()
    labels.mkdir()
    _jpeg(images / "001.jpg", rgb_image)
    _jpeg(images / "002.jpg", rgb_image[:, ::-1].copy())
    truth = np.full(rgb_image.shape[:2], 3, np.uint8)  # all grass ...
    truth[:, 150:] = 15  # ... and people on the right half
    cv2.imwrite(str(labels / "001.png"), truth)
    cv2.imwrite(str(labels / "002.png"), truth)
    out = tmp_path / "m.json"
    rc = main(["evaluate", "--images", str(images), "--labels", str(labels), "--model", str(tiny_model),
               "--risk-table", str(_free_table(tmp_path)), "--json", str(out), "--zone-radius-px", "6"])
    assert rc == 0
    lz = json.loads(out.read_text())["landing_zones"]
    assert lz["k"] == 2 and lz["images"] == 2
    n1, n5 = lz["top1"]["zones"], lz["top5"]["zones"]
    assert 1 <= n1 <= 2 and n1 <= n5 <= 10
    assert 0 <= lz["top5"]["hits"] <= n5
    assert lz["top5"]["share"] == pytest.approx(lz["top5"]["hits"] / n5)
    hit_rows = [o for im in lz["per_image"] for o in im["offending"]]
    assert sum(im["top5_hits"] for im in lz["per_image"]) == lz["top5"]["hits"] == len(hit_rows)
    for row in hit_rows:  # a hit zone touches people here, and says so
        assert row["levels"] == [5] and row["class_ids"] == [15]
    if hit_rows:
        assert lz["offending_classes"][0]["name"] == "person"
