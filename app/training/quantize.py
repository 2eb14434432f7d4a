"""Static int8 quantisation of an exported model (ONNX Runtime QDQ, per-channel weights).

Calibration runs the float model on training images preprocessed exactly like inference (fit into the
working size, normalised, padded to a multiple of 32). Activations are QUInt8, weights QInt8 in a 7-bit
range (``reduce_range``): ONNX Runtime's U8S8 kernels on AVX2 CPUs without VNNI multiply with
VPMADDUBSW, whose pairwise int16 sums saturate with full 8-bit weights (there the unreduced model lost
about 4 class-mIoU points); with 7-bit weights they cannot, so AVX2 and AVX-512-VNNI paths compute the
same sums. The quantised file gets its own card (same classes and input) so it loads like any other model.
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from app.ml.model_card import load_card, sha256_file, write_card
from app.ml.processing import fit_size, normalize, pad_to_stride, resize_image

MEASURED = ("metrics", "calibration", "domain")
"""Card sections measured on a model's own outputs: the int8 copy gets its own (evaluate/calibrate/bench)."""


class _Reader:
    """CalibrationDataReader over preprocessed images."""

    def __init__(self, batches: list[np.ndarray], input_name: str):
        self._it = iter([{input_name: b} for b in batches])

    def get_next(self):
        return next(self._it, None)


def quantize_int8(onnx_path: str | Path, out_path: str | Path, calibration_images: list[np.ndarray],
                  metrics: dict | None = None) -> Path:
    """Write a QDQ int8 copy of ``onnx_path`` calibrated on ``calibration_images`` (RGB uint8).

    Its card keeps the float card's fields but not its measurements (:data:`MEASURED`; ``metrics``, when
    given, are the quantised model's own, from ``evaluate``), and names the float model as its ``source``, which
    must stay next to it for the torch backend and fine-tuning.
    """
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    card = load_card(onnx_path)
    batches = []
    for img in calibration_images:
        w, h = fit_size(img.shape[1], img.shape[0], card.input_width, card.input_height)
        chw, _ = pad_to_stride(normalize(resize_image(img, w, h), card.mean_array, card.std_array))
        batches.append(chw[None])
    out_path = Path(out_path)
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(onnx_path), str(pre), skip_symbolic_shape=True)
        quantize_static(
            str(pre), str(out_path), _Reader(batches, "pixel_values"), quant_format=QuantFormat.QDQ,
            per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax, reduce_range=True,
        )
    source = Path(onnx_path)
    own = {k: v for k, v in card.extra.items() if k not in MEASURED}  # measurements belong to the float model
    qcard = replace(card, name=f"{card.name}-int8", onnx_file=out_path.name, sha256=sha256_file(out_path),
                    extra={**own, "metrics": metrics or {},
                           "quantization": {"kind": "static int8 QDQ, per-channel, 7-bit weights (reduce_range)",
                                            "calibration_images": len(batches),
                                            "source": {"file": source.name, "sha256": card.sha256}}})
    write_card(qcard, out_path)
    return out_path
