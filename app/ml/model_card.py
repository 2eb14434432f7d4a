"""Model cards: the JSON that travels with every ONNX model and says what it is and how good it is.

Required keys: ``name``, ``version``, ``architecture``, ``classes`` (names in id order), ``input``
(``width``, ``height``, ``mean``, ``std``), ``onnx_file`` and ``sha256`` (of the ONNX file). Optional:
``training``, ``metrics``, ``licence``, ``created``, ``quantization`` (a quantised model names the float
model it was made from: ``source`` = ``{"file", "sha256"}``, a file next to it). A card lives next to its
model as ``NAME.card.json``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from app.errors import DomainError

# Values of a card's ``architecture`` that app.ml.architectures.build_model can construct (kept here, free of
# torch, so the CLI and services can name them without the training extra installed).
LITE_ARCHITECTURES = ("lite0-segformer", "lite1-segformer", "lite2-segformer")
ARCHITECTURES = (*LITE_ARCHITECTURES, "mit-b0", "mit-b1")


class ModelCardError(DomainError, ValueError):
    """A model card that is missing, malformed or does not match its ONNX file."""


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class ModelCard:
    name: str
    version: str
    architecture: str
    classes: tuple[str, ...]
    input_width: int
    input_height: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    onnx_file: str
    sha256: str
    extra: dict = field(default_factory=dict, compare=False)  # training, metrics, licence, ...

    @property
    def mean_array(self) -> np.ndarray:
        return np.asarray(self.mean, dtype=np.float32)

    @property
    def std_array(self) -> np.ndarray:
        return np.asarray(self.std, dtype=np.float32)

    def to_dict(self) -> dict:
        return {
            **self.extra,
            "name": self.name,
            "version": self.version,
            "architecture": self.architecture,
            "classes": list(self.classes),
            "input": {"width": self.input_width, "height": self.input_height, "mean": list(self.mean),
                      "std": list(self.std)},
            "onnx_file": self.onnx_file,
            "sha256": self.sha256,
        }

    @classmethod
    def from_dict(cls, data: dict) -> ModelCard:
        try:
            inp = data["input"]
            core = {"name", "version", "architecture", "classes", "input", "onnx_file", "sha256"}
            return cls(
                name=str(data["name"]),
                version=str(data["version"]),
                architecture=str(data["architecture"]),
                classes=tuple(data["classes"]),
                input_width=int(inp["width"]),
                input_height=int(inp["height"]),
                mean=tuple(float(v) for v in inp["mean"]),
                std=tuple(float(v) for v in inp["std"]),
                onnx_file=str(data["onnx_file"]),
                sha256=str(data["sha256"]),
                extra={k: v for k, v in data.items() if k not in core},
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelCardError(f"model card is missing or has a bad field: {exc}") from exc


def card_path_for(onnx_path: str | Path) -> Path:
    """``model.onnx`` -> ``model.card.json``."""
    p = Path(onnx_path)
    return p.with_name(p.stem + ".card.json")


def load_card(onnx_path: str | Path, verify: bool = True) -> ModelCard:
    """Read the card beside ``onnx_path``; with ``verify`` the file's sha256 must match the card's."""
    path = card_path_for(onnx_path)
    try:
        card = ModelCard.from_dict(json.loads(path.read_text(encoding="utf-8")))
    except FileNotFoundError as exc:
        raise ModelCardError(f"{path}: model card not found next to {Path(onnx_path).name}") from exc
    except json.JSONDecodeError as exc:
        raise ModelCardError(f"{path}: not valid JSON ({exc})") from exc
    if verify:
        actual = sha256_file(onnx_path)
        if actual != card.sha256:
            raise ModelCardError(
                f"{onnx_path}: sha256 {actual[:12]}... does not match its card ({card.sha256[:12]}...)"
            )
    return card


def write_card(card: ModelCard, onnx_path: str | Path) -> Path:
    """Write the card beside its model atomically; returns the card's path."""
    path = card_path_for(onnx_path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(card.to_dict(), indent=1) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def write_card_section(onnx_path: str | Path, key: str, value: dict) -> Path:
    """Rewrite the card of ``onnx_path`` with ``extra[key] = value`` (a measurement of that very file:
    ``metrics``, ``calibration``, ``domain``); the sha256 is checked first."""
    card = load_card(onnx_path)
    return write_card(replace(card, extra={**card.extra, key: value}), onnx_path)


def record_cpu_figures(onnx_path: str | Path, int8_path: str, figures: dict) -> Path:
    """Rewrite the card of ``onnx_path`` with ``figures`` (measured on a CPU whose int8 kernel path is
    ``int8_path``, :func:`app.ml.cpu.int8_path`) under ``extra["metrics_by_cpu"][int8_path]``, keeping the other
    paths' entries and the card's full ``metrics``; the sha256 is checked first."""
    card = load_card(onnx_path)
    by_cpu = {**card.extra.get("metrics_by_cpu", {}), int8_path: figures}
    return write_card(replace(card, extra={**card.extra, "metrics_by_cpu": dict(sorted(by_cpu.items()))}), onnx_path)


def float_weights_file(onnx_path: str | Path) -> Path:
    """The ONNX file that holds ``onnx_path``'s trained float weights under their torch names.

    That is the file itself, unless its card says it was quantised from a float model: then the float
    model next to it (its sha256 checked against the card), since quantised initializers are not the
    trained parameters. Used by the torch backend and by fine-tuning from an exported model.
    """
    path = Path(onnx_path)
    if not card_path_for(path).is_file():
        return path
    source = load_card(path, verify=False).extra.get("quantization", {}).get("source")
    if not source:
        return path
    float_path = path.with_name(source["file"])
    if not float_path.is_file():
        raise ModelCardError(f"{path.name} was quantised from {float_path.name}, which is not next to it")
    if sha256_file(float_path) != source["sha256"]:
        raise ModelCardError(f"{float_path.name} is not the float model {path.name} was quantised from (sha256)")
    return float_path
