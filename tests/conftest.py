"""Shared fixtures: paths to ../shared, a tiny real ONNX segmentation model built with onnx.helper, and a
throwaway PostgreSQL server."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.ml.model_card import ModelCard, sha256_file, write_card
from app.ml.processing import IMAGENET_MEAN, IMAGENET_STD
from app.risk.taxonomy import CLASS_NAMES, NUM_CLASSES

SHARED = Path(__file__).resolve().parent.parent.parent / "shared"
SDD = SHARED / "data" / "sdd"


def need_shared(path: Path = SDD) -> Path:
    """Skip when ../shared is absent on a developer machine; in CI (``CI`` set) its absence fails."""
    if not path.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{path} is required in CI")
        pytest.skip(f"{path} not present")
    return path


def need_wheel() -> Path:
    """The pinned deepforest wheel (fetched into the cache when absent); skips only off CI when it cannot be had."""
    from app.training.neon_wheel import DEFAULT_CACHE, WheelError, fetch_wheel

    try:
        return fetch_wheel(DEFAULT_CACHE)
    except WheelError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"the deepforest wheel is required in CI: {exc}")
        pytest.skip(f"deepforest wheel not available: {exc}")


def need_program(name: str) -> str:
    """The path of program ``name`` (node, pdftotext); skip without it on a developer machine, fail in CI."""
    found = shutil.which(name)
    if found is None:
        if os.environ.get("CI"):
            pytest.fail(f"{name} is required in CI (.ci/run installs it)")
        pytest.skip(f"{name} not installed")
    return found


def make_tiny_model(path: Path, seed: int = 0) -> Path:
    """A real 24-class ONNX net: 4x4 stride-4 conv -> ReLU -> 1x1 conv, logits at 1/4 resolution.

    Its weights are random but fixed by ``seed``; channel biases make grass/paved/person (3/1/15)
    appear, so risk maps have several levels. A card with sha256 is written beside it.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(seed)
    w1 = rng.normal(0, 0.3, (16, 3, 4, 4)).astype(np.float32)
    w2 = rng.normal(0, 0.5, (NUM_CLASSES, 16, 1, 1)).astype(np.float32)
    b2 = np.full(NUM_CLASSES, -2.0, dtype=np.float32)
    b2[[1, 3, 15]] = [0.5, 0.8, 0.2]
    graph = helper.make_graph(
        [
            helper.make_node("Conv", ["pixel_values", "w1"], ["h"], strides=[4, 4], kernel_shape=[4, 4]),
            helper.make_node("Relu", ["h"], ["hr"]),
            helper.make_node("Conv", ["hr", "w2", "b2"], ["logits"], kernel_shape=[1, 1]),
        ],
        "tiny",
        [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["b", 3, "h", "w"])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["b", NUM_CLASSES, "h4", "w4"])],
        [numpy_helper.from_array(w1, "w1"), numpy_helper.from_array(w2, "w2"), numpy_helper.from_array(b2, "b2")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    card = ModelCard(
        name="tiny-test", version="0", architecture="tiny-conv", classes=CLASS_NAMES, input_width=256,
        input_height=192, mean=tuple(IMAGENET_MEAN.tolist()), std=tuple(IMAGENET_STD.tolist()),
        onnx_file=path.name, sha256=sha256_file(path),
        extra={"metrics": {}, "training": {"data": "none"},
               "gsd": {"reference_cm_per_px": 2.0, "trained_cm_per_px": [0.5, 4.0], "validated_cm_per_px": [0.5, 8.0]}},
    )
    write_card(card, path)
    return path


FIXTURE_MARKERS = {"browser": "browser", "postgres": "postgres", "lite0_model": "torch"}
"""A test that uses one of these fixtures (directly or through another) gets its marker, so a new test is
sorted by what it costs without being marked by hand (the markers: pyproject.toml, docs/testing.md)."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        for fixture in FIXTURE_MARKERS.keys() & set(getattr(item, "fixturenames", ())):
            item.add_marker(FIXTURE_MARKERS[fixture])


@pytest.fixture(scope="session")
def postgres():
    """Databases on a PostgreSQL server for the session (``tests.pg_server``); skips without the server binaries
    unless ``CI`` is set."""
    from tests.pg_server import databases

    with databases() as made:
        yield made


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory) -> Path:
    return make_tiny_model(tmp_path_factory.mktemp("model") / "tiny.onnx")


@pytest.fixture
def rgb_image() -> np.ndarray:
    """A 300x200 synthetic RGB image with smooth structure (not noise)."""
    y, x = np.mgrid[0:200, 0:300]
    img = np.stack([(x * 0.8) % 256, (y * 1.2) % 256, ((x + y) * 0.5) % 256], axis=2)
    return img.astype(np.uint8)


def texture(w: int, h: int, seed: int = 0) -> np.ndarray:
    """Grey texture with structure at several scales (good ORB corners)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for cell in (4, 12, 40):
        small = rng.random((h // cell + 2, w // cell + 2)).astype(np.float32)
        img += cv2.resize(small, (w + 2 * cell, h + 2 * cell), interpolation=cv2.INTER_NEAREST)[:h, :w]
    return cv2.GaussianBlur((img / 3 * 200 + 20).astype(np.uint8), (3, 3), 0)
