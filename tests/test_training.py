"""Training smoke test (loss falls, checkpoints resume) and export parity, on two real SDD images."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from app.imaging import read_image  # noqa: E402
from app.ml.model_card import load_card  # noqa: E402
from app.ml.segmenter import Segmenter  # noqa: E402
from app.training.train import TrainConfig, train  # noqa: E402

from .conftest import SDD, need_shared  # noqa: E402


def _cfg(tmp_path, **kw) -> TrainConfig:
    sdd = need_shared(SDD)
    stems = (sdd / "train.txt").read_text().split()[:2]
    (tmp_path / "train.txt").write_text("\n".join(stems))
    (tmp_path / "val.txt").write_text((sdd / "val.txt").read_text().split()[0])
    base = dict(data_root=str(sdd), train_split=str(tmp_path / "train.txt"), val_split=str(tmp_path / "val.txt"),
                out_dir=str(tmp_path / "run"), crop=96, batch=2, input_w=192, input_h=128, samples_per_image=4,
                max_minutes=None, lr=2e-3, warmup_iters=1, threads=1, rare_prob=0.0)
    return TrainConfig(**{**base, **kw})


def test_loss_falls_and_checkpoint_resumes(tmp_path):
    first = train(_cfg(tmp_path, epochs=3))
    losses = first["losses"]
    assert len(losses) == 12 and first["epochs"] == 3
    assert np.mean(losses[-3:]) < np.mean(losses[:3])  # it learns something on two images
    ck = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert ck["state"]["iter"] == 12
    resumed = train(_cfg(tmp_path, epochs=5, resume=True))
    assert resumed["iterations"] == 20 and resumed["epochs"] == 5
    assert resumed["losses"][:12] == losses  # history carried over, not restarted
    log = (tmp_path / "run" / "train.log").read_text()
    assert "resumed at iter 12" in log
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["iterations"] == 20
    assert (tmp_path / "run" / "best.pt").exists()


def test_export_parity_and_card(tmp_path):
    from app.training.export import export_checkpoint

    train(_cfg(tmp_path, epochs=1))
    sample = read_image(SDD / "images" / f"{(SDD / 'val.txt').read_text().split()[0]}.jpg")[:256, :384]
    onnx_path = tmp_path / "m.onnx"
    card, check = export_checkpoint(tmp_path / "run" / "best.pt", onnx_path, "smoke", "0", [sample])
    assert check["argmax_agreement"] > 0.999 and check["max_abs_logit_diff"] < 1e-3
    assert load_card(onnx_path).sha256 == card.sha256  # verify=True recomputes the file's hash
    assert card.input_width == 192 and card.extra["training"]["iterations"] == 4
    assert "non-commercial" in card.extra["licence"]
    a = Segmenter.from_path(onnx_path).predict(sample)
    b = Segmenter.from_path(onnx_path, backend="torch").predict(sample)
    assert (a.class_ids == b.class_ids).mean() > 0.999
