"""Where the shipped model lives and how a user's model choice is resolved (``GROUNDRISK_MODEL`` is read by
``app.config.Settings``, whose ``model`` the callers pass in)."""

from __future__ import annotations

from pathlib import Path

from app.errors import DomainError

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
SHIPPED_NAME = "groundrisk-lite0-v4-int8.onnx"
"""The default: model v4's int8 copy of ``groundrisk-lite0-v4.onnx`` (its float source, which stays beside it).
Versions 1-3 (``groundrisk-lite0-int8.onnx``, ``groundrisk-lite0-v2-int8.onnx``, ``groundrisk-lite0-v3-int8.onnx``
and their float sources) stay shipped and selectable."""


class ModelNotInstalled(DomainError, RuntimeError):
    """No model file was given and none is shipped in this installation."""


def resolve_model(path: str | Path | None = None) -> Path:
    """``path`` (a user's choice: a flag or ``Settings.model``), else the shipped model; raise if none exists."""
    if path:
        p = Path(path)
        if not p.is_file():
            raise ModelNotInstalled(f"model file {p} does not exist")
        return p
    shipped = WEIGHTS_DIR / SHIPPED_NAME
    if not shipped.is_file():
        raise ModelNotInstalled(
            f"no model is installed ({shipped} is absent): pass --model FILE.onnx, or train and export one "
            "with 'groundrisk train' and 'groundrisk export'"
        )
    return shipped


def shipped_models() -> list[Path]:
    """Every shipped model version's default (int8) file, so older versions stay selectable in the server."""
    return sorted(p.resolve() for p in WEIGHTS_DIR.glob("*-int8.onnx") if p.with_suffix(".card.json").is_file())
