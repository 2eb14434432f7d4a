"""The fixed vocabulary: the 24 SDD classes (dataset ids and colours) and the six risk levels.

Both are kept as data files next to this module (``data/sdd_classes.json``, ``data/risk_levels.json``);
this module only loads them into immutable tuples.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources

import numpy as np

IGNORE_INDEX = 255
"""Label value for "not labelled / ignore" in id masks (never a predicted class)."""


@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    color: tuple[int, int, int]


@dataclass(frozen=True)
class RiskLevel:
    level: int
    name: str
    color: tuple[int, int, int]
    definition: str


def _load(name: str) -> dict:
    return json.loads(resources.files("app.risk").joinpath("data", name).read_text(encoding="utf-8"))


CLASSES: tuple[SemanticClass, ...] = tuple(
    SemanticClass(c["id"], c["name"], tuple(c["color"])) for c in _load("sdd_classes.json")["classes"]
)
LEVELS: tuple[RiskLevel, ...] = tuple(
    RiskLevel(v["level"], v["name"], tuple(v["color"]), v["definition"]) for v in _load("risk_levels.json")["levels"]
)
NUM_CLASSES = len(CLASSES)
NUM_LEVELS = len(LEVELS)
CLASS_NAMES: tuple[str, ...] = tuple(c.name for c in CLASSES)
PERSON_CLASS_ID = CLASS_NAMES.index("person")

assert [c.id for c in CLASSES] == list(range(NUM_CLASSES)), "class ids must be 0..N-1 in file order"
assert [v.level for v in LEVELS] == list(range(NUM_LEVELS)), "levels must be 0..5 in file order"


def class_palette() -> np.ndarray:
    """(256, 3) uint8 palette indexed by class id; ids without a class (255 included) are white."""
    pal = np.full((256, 3), 255, dtype=np.uint8)
    pal[:NUM_CLASSES] = [c.color for c in CLASSES]
    return pal


def level_palette() -> np.ndarray:
    """(256, 3) uint8 palette indexed by risk level; values outside 0..5 are white."""
    pal = np.full((256, 3), 255, dtype=np.uint8)
    pal[:NUM_LEVELS] = [v.color for v in LEVELS]
    return pal
