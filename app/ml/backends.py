"""Inference backends: each maps a normalised (1, 3, h, w) float32 batch to (C, h/4, w/4) logits.

``OnnxBackend`` (ONNX Runtime, the default, no torch needed) and ``TorchBackend`` (eager torch, only with
the ``[train]`` extra). The torch backend rebuilds the network named by the model card and loads the
weights from the ONNX file's initializers (export keeps parameter names), so both run the same weights
from the one shipped file; for a quantised model, from the float model it was quantised from (named in
its card).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Protocol

import numpy as np

from app.ml.model_card import float_weights_file


class Backend(Protocol):
    name: str

    def run(self, batch: np.ndarray) -> np.ndarray: ...


def _default_threads() -> int:
    """Threads when the caller names none (``GROUNDRISK_THREADS`` is read by ``app.config.Settings``)."""
    return min(os.cpu_count() or 1, 8)


class OnnxBackend:
    name = "onnxruntime"

    def __init__(self, onnx_path: str | Path, threads: int | None = None):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.intra_op_num_threads = threads or _default_threads()
        opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(onnx_path), sess_options=opts, providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        self.threads = opts.intra_op_num_threads

    def run(self, batch: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self.input_name: batch})[0][0]


def onnx_state_dict(onnx_path: str | Path) -> dict:
    """Initializers of an ONNX file as a name -> numpy array mapping (a quantised model's: its float source's)."""
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(float_weights_file(onnx_path)))
    weights = {init.name: numpy_helper.to_array(init) for init in model.graph.initializer}
    # the exporter merges equal initializers (e.g. a fresh BatchNorm's ones/zeros) behind Identity nodes
    for node in model.graph.node:
        if node.op_type == "Identity" and node.input[0] in weights:
            weights[node.output[0]] = weights[node.input[0]]
    return weights


class TorchBackend:
    name = "torch"

    def __init__(self, onnx_path: str | Path, architecture: str, num_classes: int, threads: int | None = None,
                 bf16: bool = False):
        import torch

        from app.ml.architectures import build_model

        if threads:
            torch.set_num_threads(threads)
        self.model = build_model(architecture, num_classes, pretrained=False).eval()
        weights = onnx_state_dict(onnx_path)
        own = self.model.state_dict()
        missing = [k for k in own if k not in weights and not k.endswith("num_batches_tracked")]
        if missing:
            raise ValueError(f"{onnx_path}: ONNX initializers lack {len(missing)} parameters, e.g. {missing[0]}")
        self.model.load_state_dict({k: torch.from_numpy(weights[k].copy()) if k in weights else v
                                    for k, v in own.items()})
        self.bf16 = bf16
        self._torch = torch

    def run(self, batch: np.ndarray) -> np.ndarray:
        torch = self._torch
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            out = self.model(torch.from_numpy(batch))
        return out.float().numpy()[0]
