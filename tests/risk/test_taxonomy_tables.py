"""Taxonomy (24 SDD classes, six risk levels) and class-to-risk tables (default table, loading, validation)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from app.risk import taxonomy
from app.risk.tables import RiskTable, RiskTableError, default_table, load_table, parse_entries, parse_table
from app.risk.taxonomy import (
    CLASS_NAMES,
    CLASSES,
    IGNORE_INDEX,
    LEVELS,
    NUM_CLASSES,
    NUM_LEVELS,
    PERSON_CLASS_ID,
    class_palette,
    level_palette,
)
from tests.conftest import SDD, need_shared

# The paper's table (Loera Ponce et al., Table 2), written out by level.
PAPER_LEVELS = {
    0: ["unlabeled", "dirt", "grass", "gravel", "ar-marker"],
    1: ["paved-area", "vegetation"],
    2: ["rocks", "pool", "roof", "fence", "fence-pole"],
    3: ["water", "wall", "window", "door", "bicycle", "tree", "bald-tree", "obstacle"],
    4: ["dog", "car", "conflicting"],
    5: ["person"],
}

SDD_ORDER = [
    "unlabeled",
    "paved-area",
    "dirt",
    "grass",
    "gravel",
    "water",
    "rocks",
    "pool",
    "vegetation",
    "roof",
    "wall",
    "window",
    "door",
    "fence",
    "fence-pole",
    "person",
    "dog",
    "car",
    "bicycle",
    "tree",
    "bald-tree",
    "ar-marker",
    "obstacle",
    "conflicting",
]


def _entries(levels: list[int] | None = None) -> list[dict]:
    levels = levels if levels is not None else [0] * NUM_CLASSES
    return [{"class_id": c.id, "name": c.name, "level": lv} for c, lv in zip(CLASSES, levels)]


def _write(tmp_path, obj, name="t.json") -> str:
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj), encoding="utf-8")
    return str(p)


# --------------------------------------------------------------------------------------------- taxonomy


def test_24_classes_in_sdd_order():
    assert NUM_CLASSES == 24
    assert [c.id for c in CLASSES] == list(range(24))
    assert list(CLASS_NAMES) == SDD_ORDER
    assert PERSON_CLASS_ID == 15
    assert IGNORE_INDEX == 255


def test_classes_match_class_dict_csv():
    path = need_shared(SDD / "class_dict.csv")
    with open(path, newline="", encoding="utf-8") as f:
        rows = [[cell.strip() for cell in row] for row in csv.reader(f) if row]
    assert rows[0] == ["name", "r", "g", "b"]
    body = rows[1:]
    assert len(body) == NUM_CLASSES
    for cls, (name, r, g, b) in zip(CLASSES, body):
        assert cls.name == name
        assert cls.color == (int(r), int(g), int(b))


def test_a_few_class_colours_hand_checked():
    # From the SDD class_dict.csv: person 255,22,96; grass 0,102,0; conflicting 255,0,0; unlabeled black.
    assert CLASSES[15].color == (255, 22, 96)
    assert CLASSES[3].color == (0, 102, 0)
    assert CLASSES[23].color == (255, 0, 0)
    assert CLASSES[0].color == (0, 0, 0)


def test_level_colours_and_count():
    assert NUM_LEVELS == 6
    assert [lv.level for lv in LEVELS] == [0, 1, 2, 3, 4, 5]
    assert [lv.color for lv in LEVELS] == [
        (0, 0, 255),  # blue
        (0, 255, 255),  # cyan
        (0, 255, 0),  # green
        (255, 255, 0),  # yellow
        (255, 128, 0),  # orange
        (255, 0, 0),  # red
    ]
    assert all(lv.name and lv.definition for lv in LEVELS)


def test_taxonomy_objects_are_immutable():
    with pytest.raises(AttributeError):
        CLASSES[0].name = "x"  # frozen dataclass
    with pytest.raises(AttributeError):
        LEVELS[0].color = (1, 2, 3)


def test_class_palette():
    pal = class_palette()
    assert pal.shape == (256, 3) and pal.dtype == np.uint8
    for c in CLASSES:
        assert tuple(pal[c.id]) == c.color
    # ids 24..255 (255 included) are white
    assert (pal[NUM_CLASSES:] == 255).all()
    # a fresh copy each call: mutating one does not change the next
    pal[0] = 7
    assert tuple(taxonomy.class_palette()[0]) == (0, 0, 0)


def test_level_palette():
    pal = level_palette()
    assert pal.shape == (256, 3) and pal.dtype == np.uint8
    assert tuple(pal[0]) == (0, 0, 255)
    assert tuple(pal[4]) == (255, 128, 0)
    assert tuple(pal[5]) == (255, 0, 0)
    assert (pal[6:] == 255).all()


# --------------------------------------------------------------------------------------------- default table


def test_default_table_matches_paper():
    t = default_table()
    assert t.name == "paper-default"
    assert t.version == 1
    assert len(t.levels) == NUM_CLASSES
    by_level = {lv: sorted(CLASS_NAMES[i] for i, x in enumerate(t.levels) if x == lv) for lv in range(NUM_LEVELS)}
    assert by_level == {lv: sorted(names) for lv, names in PAPER_LEVELS.items()}
    # every class listed exactly once in the paper table
    assert sorted(n for names in PAPER_LEVELS.values() for n in names) == sorted(SDD_ORDER)
    assert t.levels[PERSON_CLASS_ID] == 5


def test_default_table_lut():
    lut = default_table().lut()
    assert lut.shape == (256,) and lut.dtype == np.uint8
    # person -> 5, car -> 4, water -> 3, roof -> 2, paved-area -> 1, grass -> 0
    assert [lut[15], lut[17], lut[5], lut[9], lut[1], lut[3]] == [5, 4, 3, 2, 1, 0]
    assert lut[IGNORE_INDEX] == 255
    assert (lut[NUM_CLASSES:] == 255).all()


def test_to_dict_round_trips():
    t = default_table()
    d = t.to_dict()
    assert [e["name"] for e in d["entries"]] == SDD_ORDER
    assert parse_table(json.loads(json.dumps(d))) == t


def test_load_table_round_trip(tmp_path):
    levels = [i % 6 for i in range(NUM_CLASSES)]
    path = _write(tmp_path, {"name": "  mine  ", "version": 3, "note": "n", "entries": _entries(levels)})
    t = load_table(path)
    assert t == RiskTable(name="mine", version=3, levels=tuple(levels), note="n")  # name stripped


def test_entries_may_be_in_any_order_and_omit_name():
    levels = [(i * 5) % 6 for i in range(NUM_CLASSES)]
    entries = [{"class_id": i, "level": lv} for i, lv in enumerate(levels)][::-1]
    assert parse_entries(entries) == tuple(levels)


def test_version_defaults_to_1_and_note_to_empty():
    t = parse_table({"name": "x", "entries": _entries(), "note": None})
    assert t.version == 1 and t.note == ""


# --------------------------------------------------------------------------------------------- refusals


def test_load_table_malformed_json(tmp_path):
    path = _write(tmp_path, '{"name": "x", "entries": [')
    with pytest.raises(RiskTableError, match="not valid JSON") as ei:
        load_table(path)
    assert path in str(ei.value)
    assert "line 1" in str(ei.value)  # the JSON error's position is reported


def test_load_table_not_utf8(tmp_path):
    p = tmp_path / "bin.json"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(RiskTableError, match="not valid JSON"):
        load_table(p)


def test_load_table_missing_file(tmp_path):
    with pytest.raises(RiskTableError, match="cannot read"):
        load_table(tmp_path / "nope.json")


def test_load_table_missing_class(tmp_path):
    entries = [e for e in _entries() if e["name"] != "person"]
    path = _write(tmp_path, {"name": "x", "entries": entries})
    with pytest.raises(RiskTableError, match="table misses classes: person") as ei:
        load_table(path)
    assert str(ei.value).startswith(path)


def test_missing_several_classes_lists_them():
    entries = _entries()[:22]  # drops obstacle (22) and conflicting (23)
    with pytest.raises(RiskTableError, match="misses classes: obstacle, conflicting"):
        parse_entries(entries)


@pytest.mark.parametrize("bad_level", [6, -1, 2.0, "3", None])
def test_level_out_of_range_or_not_int(tmp_path, bad_level):
    entries = _entries()
    entries[15]["level"] = bad_level
    path = _write(tmp_path, {"name": "x", "entries": entries})
    with pytest.raises(RiskTableError) as ei:
        load_table(path)
    msg = str(ei.value)
    assert "entry 15 (person)" in msg
    assert f"level {bad_level!r} is outside 0..5" in msg


@pytest.mark.parametrize("value", [True, False])
def test_bool_level_refused(value):
    entries = _entries()
    entries[3]["level"] = value  # bool is an int subclass: must still be refused
    with pytest.raises(RiskTableError, match=rf"entry 3 \(grass\): level {value} is outside"):
        parse_entries(entries)


def test_bool_class_id_refused():
    entries = _entries()
    entries[1] = {"class_id": True, "level": 0}
    with pytest.raises(RiskTableError, match="entry 1: unknown class_id True"):
        parse_entries(entries)


@pytest.mark.parametrize("cid", [24, -1, "3", 3.0])
def test_unknown_class_id(cid):
    entries = _entries()
    entries[0] = {"class_id": cid, "level": 0}
    with pytest.raises(RiskTableError, match=r"entry 0: unknown class_id .* \(expected 0..23\)"):
        parse_entries(entries)


def test_duplicate_class(tmp_path):
    entries = _entries() + [{"class_id": 17, "name": "car", "level": 4}]
    path = _write(tmp_path, {"name": "x", "entries": entries})
    with pytest.raises(RiskTableError, match=r"class 17 \(car\) appears twice"):
        load_table(path)


def test_wrong_name(tmp_path):
    entries = _entries()
    entries[5]["name"] = "lake"
    path = _write(tmp_path, {"name": "x", "entries": entries})
    with pytest.raises(RiskTableError, match="entry 5: class_id 5 is 'water', not 'lake'"):
        load_table(path)


def test_entry_not_an_object_or_lacking_keys():
    with pytest.raises(RiskTableError, match="entry 0 must be an object with 'class_id' and 'level'"):
        parse_entries([[0, 0]])
    with pytest.raises(RiskTableError, match="entry 2 must be an object"):
        parse_entries(_entries()[:2] + [{"class_id": 2}])


def test_entries_not_a_list():
    with pytest.raises(RiskTableError, match="'entries' must be a list"):
        parse_table({"name": "x", "entries": {"0": 0}})
    with pytest.raises(RiskTableError, match="'entries' must be a list"):
        parse_table({"name": "x"})


@pytest.mark.parametrize(
    "data, fragment",
    [
        ([], "must be a JSON object"),
        ({"entries": []}, "'name' must be a non-empty string"),
        ({"name": "   ", "entries": []}, "'name' must be a non-empty string"),
        ({"name": 5, "entries": []}, "'name' must be a non-empty string"),
        ({"name": "x", "version": 0, "entries": []}, "'version' must be a positive integer, got 0"),
        ({"name": "x", "version": True, "entries": []}, "'version' must be a positive integer, got True"),
        ({"name": "x", "version": "2", "entries": []}, "'version' must be a positive integer, got '2'"),
        ({"name": "x", "note": 3, "entries": []}, "'note' must be a string"),
    ],
)
def test_table_header_refusals(data, fragment):
    with pytest.raises(RiskTableError) as ei:
        parse_table(data)
    assert fragment in str(ei.value)


def test_risk_table_error_is_value_error():
    assert issubclass(RiskTableError, ValueError)
