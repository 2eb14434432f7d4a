"""End-to-end tests of the ``groundrisk`` CLI with a tiny real ONNX model (and real files)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from app.cli import main
from app.risk.tables import default_table
from tests.conftest import SDD, make_tiny_model, need_shared


def _write_jpeg(path: Path, img: np.ndarray) -> Path:
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def test_predict_writes_every_output_and_continues_after_bad_files(tmp_path, tiny_model, rgb_image, capsys):
    good = _write_jpeg(tmp_path / "a.jpg", rgb_image)
    truncated = tmp_path / "b.jpg"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    text = tmp_path / "c.jpg"
    text.write_text("not an image")
    out = tmp_path / "out"
    rc = main(["predict", str(truncated), str(good), str(text), str(tmp_path / "missing.png"), "--out", str(out),
               "--model", str(tiny_model)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "b.jpg: corrupt or truncated" in err and "c.jpg: not an image" in err and "missing.png: cannot read" in err
    names = {p.name for p in out.iterdir()}
    assert names == {f"a.{s}" for s in ("class.png", "class.color.png", "risk.png", "risk.color.png", "overlay.jpg",
                                        "confidence.png", "confidence.color.png", "json")}
    ids = cv2.imread(str(out / "a.class.png"), cv2.IMREAD_UNCHANGED)
    risk = cv2.imread(str(out / "a.risk.png"), cv2.IMREAD_UNCHANGED)
    assert ids.shape == risk.shape == rgb_image.shape[:2]
    # the shipped decision rule only raises levels above the table applied to the classes (tests/risk/test_decision.py)
    assert (risk >= default_table().lut()[ids]).all()
    info = json.loads((out / "a.json").read_text())
    assert info["model"]["name"] == "tiny-test" and info["risk_table"] == {"name": "paper-default", "version": 1}
    assert abs(sum(info["level_shares"].values()) + info["uncertain_share"] - 1) < 1e-9  # uncertain: in no level
    shares = np.bincount(risk.ravel(), minlength=6)[:6] / risk.size
    assert np.allclose([info["level_shares"][str(k)] for k in range(6)], shares)


def test_predict_buffers_and_custom_table(tmp_path, tiny_model, rgb_image):
    img = _write_jpeg(tmp_path / "a.jpg", rgb_image)
    table = default_table().to_dict()
    for e in table["entries"]:
        e["level"] = 5 if e["name"] == "grass" else 0
    (tmp_path / "t.json").write_text(json.dumps({**table, "name": "grass-is-lava", "version": 3}))
    plain, grown, metric = tmp_path / "plain", tmp_path / "grown", tmp_path / "metric"
    args = [str(img), "--model", str(tiny_model), "--risk-table", str(tmp_path / "t.json"), "--rule", "argmax"]
    assert main(["predict", *args, "--out", str(plain), "--buffers", "none"]) == 0
    assert main(["predict", *args, "--out", str(grown)]) == 0  # default buffers, no ground scale: 16 px for people
    assert main(["predict", *args, "--out", str(metric), "--gsd-cm", "50"]) == 0  # 2 m at 0.5 m/px: 4 px
    a, b, m = (cv2.imread(str(d / "a.risk.png"), cv2.IMREAD_UNCHANGED) for d in (plain, grown, metric))
    ids = cv2.imread(str(plain / "a.class.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(a == 5, ids == 3)
    assert 0 < (a == 5).sum() < (m == 5).sum() < (b == 5).sum()  # the buffer grows the level-5 area, by its radius
    assert np.all(b >= a) and np.all(m >= a)
    info = json.loads((grown / "a.json").read_text())
    assert info["risk_table"] == {"name": "grass-is-lava", "version": 3}
    assert info["buffers"]["radii_px"]["5"] == 16 and "no ground scale" in info["buffers"]["summary"]
    assert json.loads((metric / "a.json").read_text())["buffers"]["radii_px"]["5"] == 4
    assert json.loads((plain / "a.json").read_text())["buffers"]["summary"] == "no safety buffers"


def test_bad_risk_table_and_missing_model_are_one_line_errors(tmp_path, tiny_model, rgb_image, capsys):
    img = _write_jpeg(tmp_path / "a.jpg", rgb_image)
    bad = default_table().to_dict()
    bad["entries"][15]["level"] = 7
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    rc = main(["predict", str(img), "--out", str(tmp_path / "o"), "--model", str(tiny_model),
               "--risk-table", str(tmp_path / "bad.json")])
    assert rc == 2
    assert "person" in capsys.readouterr().err
    rc = main(["predict", str(img), "--out", str(tmp_path / "o"), "--model", str(tmp_path / "nope.onnx")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err


def test_evaluate_json_plots_and_bad_labels(tmp_path, tiny_model, rgb_image, capsys):
    images, labels = tmp_path / "images", tmp_path / "labels"
    images.mkdir()
    labels.mkdir()
    for stem in ("x", "y"):
        _write_jpeg(images / f"{stem}.jpg", rgb_image)
    # label "x": the model's own prediction -> perfect scores on x
    assert main(["predict", str(images / "x.jpg"), "--out", str(tmp_path / "p"), "--model", str(tiny_model)]) == 0
    (labels / "x.png").write_bytes((tmp_path / "p" / "x.class.png").read_bytes())
    cv2.imwrite(str(labels / "y.png"), np.zeros((10, 10), np.uint8))  # wrong size
    capsys.readouterr()
    rc = main(["evaluate", "--images", str(images), "--labels", str(labels), "--model", str(tiny_model),
               "--json", str(tmp_path / "m.json"), "--plots", str(tmp_path / "plots")])
    captured = capsys.readouterr()
    assert rc == 2 and "y.png: label is 10x10" in captured.err
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["images"] == 1 and m["images_per_s"] > 0
    assert m["classes"]["acc"] == 1.0 and m["classes"]["miou"] == 1.0 and m["risk"]["miou"] == 1.0
    assert set(m["risk"]) >= {"acc", "miou", "f1", "bal_acc", "per_class_iou", "confusion"}
    assert {p.name for p in (tmp_path / "plots").iterdir()} == {"risk_confusion.png", "class_confusion.png",
                                                                 "class_iou.png", "risk_iou.png"}


def test_console_script_help_runs_without_torch_import():
    code = "import sys; from app.cli import build_parser; build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_an_expected_error_is_one_line_and_exit_2(tmp_path, tiny_model, rgb_image, capsys):
    img = _write_jpeg(tmp_path / "a.jpg", rgb_image)
    args = ["predict", str(img), "--out", str(tmp_path / "o"), "--model", str(tiny_model)]
    assert main([*args, "--zone-top", "-1"]) == 2  # a bad value, refused by the zone parameters
    assert capsys.readouterr().err == "groundrisk: error: landing zones: top_n must be >= 0, got -1\n"
    missing = tmp_path / "no-rule.json"
    assert main([*args, "--rule", str(missing)]) == 2  # a missing input file
    assert capsys.readouterr().err == f"groundrisk: error: {missing}: No such file or directory\n"
    (tmp_path / "r.json").write_text("{")
    assert main([*args, "--rule", str(tmp_path / "r.json")]) == 2
    assert capsys.readouterr().err.startswith(f"groundrisk: error: {tmp_path / 'r.json'}: not JSON")
    # the console entry, in its own process: the same single line, no traceback
    run = subprocess.run([sys.executable, "-m", "app.cli", "evaluate", "--images", str(tmp_path / "none"),
                          "--labels", str(tmp_path)], capture_output=True, text=True)
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr == f"groundrisk: error: {tmp_path / 'none'}: not a directory\n"


def test_evaluate_on_shared_val_images(tmp_path, tiny_model):
    sdd = need_shared(SDD)
    stems = (sdd / "val.txt").read_text().split()[:2]
    (tmp_path / "split.txt").write_text("\n".join(stems))
    rc = main(["evaluate", "--images", str(sdd / "images"), "--labels", str(sdd / "labels"), "--split",
               str(tmp_path / "split.txt"), "--model", str(tiny_model), "--json", str(tmp_path / "m.json")])
    assert rc == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["images"] == 2
    assert sum(map(sum, m["classes"]["confusion"])) == 2 * 1500 * 1000




def test_bad_settings_and_rules_are_one_line_errors(tmp_path, tiny_model, rgb_image, capsys, monkeypatch):
    monkeypatch.setenv("GROUNDRISK_THREADS", "abc")
    assert main(["db", "upgrade", "--data-dir", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "GROUNDRISK_THREADS='abc'" in err and "Traceback" not in err
    monkeypatch.delenv("GROUNDRISK_THREADS")
    img = _write_jpeg(tmp_path / "a.jpg", rgb_image)
    (tmp_path / "r.json").write_text(json.dumps({"name": "x", "version": 1, "thresholds": {"5": 2}}))
    assert main(["predict", str(img), "--out", str(tmp_path / "o"), "--model", str(tiny_model), "--rule",
                 str(tmp_path / "r.json")]) == 2
    assert "threshold for level 5 must be in (0, 1]" in capsys.readouterr().err


def test_predict_reads_model_and_threads_through_the_settings(tmp_path, tiny_model, rgb_image, capsys, monkeypatch):
    img = _write_jpeg(tmp_path / "a.jpg", rgb_image)
    monkeypatch.setenv("GROUNDRISK_MODEL", str(tiny_model))
    monkeypatch.setenv("GROUNDRISK_THREADS", "0")  # checked like the server's: at least 1
    assert main(["predict", str(img), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "GROUNDRISK_THREADS" in err and "Traceback" not in err
    assert main(["predict", str(img), "--out", str(tmp_path / "o"), "--threads", "1"]) == 0  # a flag wins
    assert json.loads((tmp_path / "o" / "a.json").read_text())["model"]["name"] == "tiny-test"
    monkeypatch.setenv("GROUNDRISK_MODEL", str(tmp_path / "nope.onnx"))
    assert main(["predict", str(img), "--out", str(tmp_path / "p"), "--threads", "1"]) == 2
    assert "nope.onnx does not exist" in capsys.readouterr().err


def test_record_cpu_keeps_the_full_metrics_and_each_cpu_kinds_figures(tmp_path, rgb_image):
    from app.ml.cpu import cpu_info
    from app.ml.model_card import load_card, record_cpu_figures

    tiny_model = make_tiny_model(tmp_path / "own.onnx")  # its card is rewritten: not the session's shared one
    images, labels = tmp_path / "images", tmp_path / "labels"
    images.mkdir()
    labels.mkdir()
    _write_jpeg(images / "x.jpg", rgb_image)
    assert main(["predict", str(images / "x.jpg"), "--out", str(tmp_path / "p"), "--model", str(tiny_model)]) == 0
    (labels / "x.png").write_bytes((tmp_path / "p" / "x.class.png").read_bytes())
    record_cpu_figures(tiny_model, "elsewhere", {"class_miou": 0.5})  # as a run on another CPU kind left it
    args = ["evaluate", "--images", str(images), "--labels", str(labels), "--model", str(tiny_model)]
    assert main([*args, "--record-cpu"]) == 0
    extra = load_card(tiny_model).extra
    path = cpu_info()["int8_path"]
    assert extra["metrics"] == {} and set(extra["metrics_by_cpu"]) == {"elsewhere", path}
    here = extra["metrics_by_cpu"][path]
    assert here["cpu"]["int8_path"] == path and here["images"] == 1 and here["class_miou"] == 1.0
    assert here["model_sha256"] == load_card(tiny_model).sha256 and "rule_high_risk_called_safe" in here
    assert here["rule"].startswith("conservative v")  # the rule that figure is under
    assert main([*args, "--write-card"]) == 0  # the full metrics too, and this kind's entry again
    extra = load_card(tiny_model).extra
    assert extra["metrics"]["classes"]["miou"] == 1.0 and extra["metrics_by_cpu"]["elsewhere"] == {"class_miou": 0.5}
