"""Class-to-risk tables: loading, validation and the paper's default table.

A table is data (JSON): ``{"name", "version", "note", "entries": [{"class_id", "name", "level"}, ...]}``
with exactly one entry per SDD class. :func:`parse_table` refuses anything else with a
:class:`RiskTableError` whose message names the problem.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from app.errors import DomainError
from app.risk.taxonomy import CLASSES, IGNORE_INDEX, NUM_CLASSES, NUM_LEVELS


class RiskTableError(DomainError, ValueError):
    """A risk table that cannot be used; the message says why."""


@dataclass(frozen=True)
class RiskTable:
    """A table version as a value (hashable: it keys the map engine's caches)."""

    name: str
    version: int
    levels: tuple[int, ...]  # levels[class_id] -> risk level
    note: str = ""
    id: int | None = None  # the stored version's id (None: a table from a file or the default)

    def lut(self) -> np.ndarray:
        """(256,) uint8 lookup table class id -> level; the ignore id maps to itself (255)."""
        lut = np.full(256, IGNORE_INDEX, dtype=np.uint8)
        lut[:NUM_CLASSES] = self.levels
        return lut

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "version": self.version,
            "note": self.note,
            "entries": [{"class_id": c.id, "name": c.name, "level": lv} for c, lv in zip(CLASSES, self.levels)],
        }


def parse_entries(entries: object) -> tuple[int, ...]:
    """Validate a list of ``{"class_id", "level"}`` items and return the level per class id."""
    if not isinstance(entries, list):
        raise RiskTableError("'entries' must be a list of {class_id, level} objects")
    levels: dict[int, int] = {}
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or "class_id" not in e or "level" not in e:
            raise RiskTableError(f"entry {i} must be an object with 'class_id' and 'level'")
        cid, lv = e["class_id"], e["level"]
        if isinstance(cid, bool) or not isinstance(cid, int) or not 0 <= cid < NUM_CLASSES:
            raise RiskTableError(f"entry {i}: unknown class_id {cid!r} (expected 0..{NUM_CLASSES - 1})")
        if isinstance(lv, bool) or not isinstance(lv, int) or not 0 <= lv < NUM_LEVELS:
            raise RiskTableError(
                f"entry {i} ({CLASSES[cid].name}): level {lv!r} is outside 0..{NUM_LEVELS - 1}"
            )
        if "name" in e and e["name"] != CLASSES[cid].name:
            raise RiskTableError(f"entry {i}: class_id {cid} is '{CLASSES[cid].name}', not {e['name']!r}")
        if cid in levels:
            raise RiskTableError(f"class {cid} ({CLASSES[cid].name}) appears twice")
        levels[cid] = lv
    missing = [CLASSES[c].name for c in range(NUM_CLASSES) if c not in levels]
    if missing:
        raise RiskTableError(f"table misses classes: {', '.join(missing)}")
    return tuple(levels[c] for c in range(NUM_CLASSES))


def parse_table(data: object) -> RiskTable:
    """Build a :class:`RiskTable` from decoded JSON, or raise :class:`RiskTableError`."""
    if not isinstance(data, dict):
        raise RiskTableError("a risk table must be a JSON object")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise RiskTableError("'name' must be a non-empty string")
    version = data.get("version", 1)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise RiskTableError(f"'version' must be a positive integer, got {version!r}")
    note = data.get("note", "") or ""
    if not isinstance(note, str):
        raise RiskTableError("'note' must be a string")
    return RiskTable(name=name.strip(), version=version, levels=parse_entries(data.get("entries")), note=note)


def load_table(path: str | Path) -> RiskTable:
    """Read a table file; malformed JSON is reported with its position."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RiskTableError(f"{path}: cannot read ({exc.strerror})") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RiskTableError(f"{path}: not valid JSON ({exc})") from exc
    try:
        return parse_table(data)
    except RiskTableError as exc:
        raise RiskTableError(f"{path}: {exc}") from exc


def default_table() -> RiskTable:
    """The paper's table (Loera Ponce et al., Table 2), shipped as ``data/default_risk_table.json``."""
    text = resources.files("app.risk").joinpath("data", "default_risk_table.json").read_text(encoding="utf-8")
    return parse_table(json.loads(text))
