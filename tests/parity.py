"""Shared JSON fixtures for the rules the browser's ES modules and the server's Python both apply
(docs/architecture.md, "Shared rules").

Each fixture under ``tests/fixtures/parity`` holds inputs and the outputs the *Python* functions give for them;
nothing in it is typed by hand. ``tests/ml/test_parity.py`` checks that the files are what the Python functions
give now, ``tests/web/js/parity.test.mjs`` that the JS functions give the same. After changing one of the
rules (or its inputs below), rewrite the files with ``.venv/bin/python -m tests.parity`` and make the JS agree.
"""

from __future__ import annotations

import io
import json
import tempfile
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from PIL import Image

from app import models
from app.ml.superpixels import encode_ids
from app.risk.render import encode_png
from app.risk.tables import RiskTableError, default_table, parse_entries
from app.risk.taxonomy import CLASSES, IGNORE_INDEX, NUM_CLASSES, NUM_LEVELS
from app.services import labels, risk_tables
from app.storage import Storage

FIXTURES = Path(__file__).parent / "fixtures" / "parity"


def _classes() -> list[dict]:
    return [{"id": c.id, "name": c.name} for c in CLASSES]


def _shipped_entries() -> list[dict]:
    return default_table().to_dict()["entries"]


def _entry_cases() -> list[tuple[str, object]]:
    """(what, entries) inputs of the risk-table validation: the shipped table and one fault of each kind."""
    ok = _shipped_entries()

    def with_entry(i: int, **change) -> list[dict]:
        out = [dict(e) for e in ok]
        out[i].update(change)
        return out

    bare = [{"class_id": e["class_id"], "level": e["level"]} for e in ok]
    cases: list[tuple[str, object]] = [
        ("the shipped table (an export: names given)", ok),
        ("no names", bare),
        ("another order", bare[::-1]),
        ("extra keys are ignored", [{**e, "note": "x"} for e in bare]),
        ("entries is not a list", {"0": 1}),
        ("no entries", None),
        ("entries is a string", "entries"),
        ("a class missing", bare[:5] + bare[6:]),
        ("two classes missing", bare[2:]),
        ("a class twice", [*bare, bare[3]]),
        ("an entry is a number", [*bare[:2], 7, *bare[3:]]),
        ("an entry is a list", [[0, 0], *bare[1:]]),
        ("an entry without a level", [{"class_id": 0}, *bare[1:]]),
        ("an entry without a class_id", [{"level": 0}, *bare[1:]]),
        ("a name that is not the class's", with_entry(4, name="grass")),
        ("a name that is not a string", with_entry(4, name=4)),
        ("a name that is null", with_entry(4, name=None)),
    ]
    for bad in (NUM_CLASSES, -1, "3", True, False, None, 2.5, [1], {"id": 1}):
        cases.append((f"class_id {json.dumps(bad)}", with_entry(2, class_id=bad)))
    for bad in (NUM_LEVELS, -1, "2", True, None, 1.5, [2]):
        cases.append((f"level {json.dumps(bad)}", with_entry(6, level=bad)))
    cases.append(("a string with a quote", with_entry(2, class_id="it's")))
    return cases


def risk_table_entries() -> dict:
    """Risk-table entries -> levels or the refusal's message (``app.risk.tables.parse_entries``;
    ``static/js/table_logic.js`` ``parseEntries``, the risk-table page's import)."""
    cases = []
    for what, entries in _entry_cases():
        try:
            cases.append({"what": what, "entries": entries, "levels": list(parse_entries(entries))})
        except RiskTableError as exc:
            cases.append({"what": what, "entries": entries, "error": str(exc)})
    return {"rule": "risk-table entries: validation and levels", "classes": _classes(), "num_levels": NUM_LEVELS,
            "cases": cases}


def _tables() -> list[tuple[str, list[int]]]:
    rng = np.random.default_rng(14)
    return [("shipped", list(default_table().levels)), ("all 0", [0] * NUM_CLASSES),
            ("all 5", [NUM_LEVELS - 1] * NUM_CLASSES),
            ("random", [int(v) for v in rng.integers(0, NUM_LEVELS, NUM_CLASSES)])]


def table_diff() -> dict:
    """The level changes between two versions of a table (``app.services.risk_tables.public``'s ``diff``;
    ``static/js/table_logic.js`` ``diffLevels``, the risk-table page's changed rows)."""
    def row(version: int, levels: list[int]) -> models.RiskTable:
        return models.RiskTable(id=version, name="t", version=version, note="", levels=levels, author="parity",
                                is_default=False, created_at=datetime(2025, 1, 1, tzinfo=UTC))

    cases = []
    tables = _tables()
    for (a_name, before), (b_name, after) in [(tables[0], tables[0]), *zip(tables, tables[1:]), (tables[3], tables[0])]:
        session = SimpleNamespace(scalar=lambda _query, prev=row(1, before): prev)  # _previous's one query
        public = risk_tables.public(session, row(2, after))
        cases.append({"what": f"{a_name} -> {b_name}", "before": before, "after": after,
                      "diff": [d.model_dump() for d in public.diff]})
    return {"rule": "level changes between table versions", "classes": _classes(), "cases": cases}


def _rgba(png: bytes) -> list[int]:
    """A PNG's pixels as a browser canvas decodes them (no colour management): flat RGBA bytes."""
    return list(np.asarray(Image.open(io.BytesIO(png)).convert("RGBA")).ravel().tolist())


def data_pngs() -> dict:
    """The server's data PNGs as the browser decodes them: class / risk-level / confidence grids (grey value
    in R; ``app.risk.render.encode_png``; ``static/js/readout.js`` ``sample``, ``editor/tools.js``
    ``redChannel``), superpixel ids (R + 256 G; ``app.ml.superpixels.encode_ids``; ``tools.js``
    ``superpixelIds``), a GrabCut answer (selected where R > 127; ``app.maps.assist.cut_png``'s
    encoding; ``editor/assist.js`` ``maskIndices``) and a reviewer's compare layer (``app.services.labels
    .diff_png``: R = prediction class, G = label class, opaque where they differ; ``static/js/compare.js``
    ``diffAt``, ``countChanged``)."""
    rng = np.random.default_rng(16)
    h, w = 5, 7
    ids = rng.integers(0, NUM_CLASSES, (h, w)).astype(np.uint8)
    ids[0, :3] = IGNORE_INDEX
    conf = rng.integers(0, 256, (h, w)).astype(np.uint8)
    levels = default_table().lut()[ids]
    sp = rng.integers(0, 700, (h, w)).astype(np.int32)  # over 255: G carries the high byte
    mask = rng.random((h, w)) > 0.5
    label = ids.copy()
    label[2:4, 1:5] = 3
    label[4, 6] = IGNORE_INDEX
    with tempfile.TemporaryDirectory() as tmp:
        storage = Storage(Path(tmp))
        put = lambda a: storage.put("mask", encode_png(a))  # noqa: E731
        diff, changed = labels.diff_png(storage, SimpleNamespace(mask_sha256=put(label),
                                                                 prediction=SimpleNamespace(mask_sha256=put(ids))))
    cases = [{"what": what, "kind": "grey", "width": w, "height": h, "rgba": _rgba(encode_png(a)),
              "values": a.ravel().tolist()}
             for what, a in (("classes", ids), ("confidence", conf), ("risk levels", levels))]
    cases.append({"what": "superpixel ids", "kind": "superpixels", "width": w, "height": h,
                  "rgba": _rgba(encode_png(encode_ids(sp))), "ids": sp.ravel().tolist()})
    cases.append({"what": "a GrabCut answer", "kind": "grabcut", "width": w, "height": h,
                  "rgba": _rgba(encode_png(mask.astype(np.uint8) * 255)), "indices": np.flatnonzero(mask).tolist()})
    cases.append({"what": "a label against its prediction", "kind": "diff", "width": w, "height": h,
                  "rgba": _rgba(diff), "changed": changed,
                  "pixels": [None if b == a else {"before": int(b), "after": int(a)}
                             for b, a in zip(ids.ravel(), label.ravel())]})
    return {"rule": "data PNGs decoded by the browser", "cases": cases}


BUILDERS: dict[str, Callable[[], dict]] = {"risk_table_entries": risk_table_entries,
                                           "table_diff": table_diff, "data_pngs": data_pngs}


def dumps(data: dict) -> str:
    """JSON text of a fixture: its header, then one case per line (readable diffs)."""
    data = dict(data)
    cases = data.pop("cases", None)
    if cases is None:
        return json.dumps(data, indent=1) + "\n"
    head = json.dumps(data)[:-1]
    return head + ', "cases": [\n' + ",\n".join(" " + json.dumps(c) for c in cases) + "\n]}\n"


def build(name: str) -> dict:
    """Fixture ``name`` as the Python functions give it now (through JSON, as the file holds it)."""
    return json.loads(dumps(BUILDERS[name]()))


def write() -> list[Path]:
    FIXTURES.mkdir(parents=True, exist_ok=True)
    out = []
    for name, builder in BUILDERS.items():
        path = FIXTURES / f"{name}.json"
        path.write_text(dumps(builder()), encoding="utf-8")
        out.append(path)
    return out


if __name__ == "__main__":
    for p in write():
        print(p)
