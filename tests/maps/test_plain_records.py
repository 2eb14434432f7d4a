"""Issue 36 (3): the map engine needs no ORM. It reads the fields of the records it is handed
(:mod:`app.maps.records`), so plain frozen dataclasses with those fields, no database and no session, draw the
risk layer, count its shares and search its landing zones from a real store of real PNG and probability files:
the conservative rule marks the grass the model doubts (P(person) 0.6) uncertain, treat as 5, argmax leaves it
level 0, a certified label is the record everywhere (no rule), and the zones keep off the people and the doubt."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import pytest

from app.maps import layers, zones
from app.risk.buffers import NONE as NO_BUFFERS
from app.risk.decision import ARGMAX, UNCERTAIN_BASE, default_rule
from app.risk.render import encode_png
from app.risk.tables import default_table
from app.risk.taxonomy import NUM_CLASSES, PERSON_CLASS_ID
from app.storage import Storage

GRASS = 3
W, H = 96, 64
PEOPLE = (slice(8, 24), slice(64, 80))  # rows, columns: person pixels the model is sure of (P 0.95)
PROBABLE = (slice(12, 20), slice(68, 76))  # PEOPLE away from its bilinear edge (where P(person) < 0.8)
DOUBT = (slice(32, 56), slice(8, 32))  # grass pixels it gives P(person) = 0.6
INNER = (slice(36, 52), slice(12, 28))  # DOUBT away from its bilinear edge


@dataclass(frozen=True)
class Prediction:
    id: int
    mask_sha256: str
    confidence_sha256: str
    probs_sha256: str | None
    status: str = "done"
    class_shares: tuple[float, ...] | None = None
    domain: dict | None = None


@dataclass(frozen=True)
class Media:
    sha256: str
    predictions: tuple[Prediction, ...]
    id: int = 1
    filename: str = "plain.png"
    mime: str = "image/png"
    width: int = W
    height: int = H
    preview_sizes: tuple[int, ...] = field(default=())
    altitude_m: float | None = None
    focal_length_mm: float | None = None
    flight: None = None


@dataclass(frozen=True)
class Label:
    mask_sha256: str
    certified: bool


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> tuple[Storage, Media, str]:
    """(the store, a media whose prediction stored a mask, confidence and probabilities, a certified label's mask
    sha: the prediction's classes)."""
    storage = Storage(tmp_path_factory.mktemp("store"))
    ids = np.full((H, W), GRASS, np.uint8)
    ids[PEOPLE] = PERSON_CLASS_ID
    probs = np.zeros((NUM_CLASSES, H // 4, W // 4), np.float32)
    probs[GRASS] = 1.0
    for rows, cols, p_person in ((*PEOPLE, 0.95), (*DOUBT, 0.6)):
        quarter = slice(rows.start // 4, rows.stop // 4), slice(cols.start // 4, cols.stop // 4)
        probs[(PERSON_CLASS_ID, *quarter)], probs[(GRASS, *quarter)] = p_person, 1.0 - p_person
    mask = storage.put("mask", encode_png(ids))
    pred = Prediction(7, mask, storage.put("confidence", encode_png(np.full((H, W), 230, np.uint8))),
                      storage.put("probs", layers.encode_probs(probs)))
    return storage, Media(sha256="0" * 64, predictions=(pred,)), mask


def risk_data(storage: Storage, key: layers.LayerKey) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(layers.render_png(storage, key), np.uint8), cv2.IMREAD_UNCHANGED)


def test_the_risk_layer_is_drawn_from_plain_records(stored):
    storage, media, _ = stored
    pred = media.predictions[0]
    conservative = layers.layer_key(media, pred, default_table(), "risk-data", None, default_rule(), NO_BUFFERS)
    argmax = layers.layer_key(media, pred, default_table(), "risk-data", None, ARGMAX, NO_BUFFERS)
    assert conservative.rule == default_rule() and conservative.probs_sha == pred.probs_sha256
    ruled, plain = risk_data(storage, conservative), risk_data(storage, argmax)
    assert ruled.shape == plain.shape == (H, W)
    assert (plain[PEOPLE] == 5).all() and (ruled[PROBABLE] == 5).all()
    assert np.isin(ruled[PEOPLE], (5, UNCERTAIN_BASE + 5)).all()  # its edge: less sure, uncertain, treat as 5
    assert (ruled[INNER] == UNCERTAIN_BASE + 5).all()  # doubted grass: uncertain, treat as a person
    assert (plain[DOUBT] == 0).all()  # argmax calls it grass
    assert (ruled[:, 40:56] == 0).all() and (plain[:, 40:56] == 0).all()  # sure grass, both ways


def test_shares_and_a_certified_label_from_plain_records(stored):
    storage, media, mask = stored
    pred = media.predictions[0]
    got = layers.map_shares(storage, media, pred, default_table(), default_rule(), NO_BUFFERS)
    assert got.used == default_rule() and got.rule == default_rule().label()
    assert sum(got.level_shares) + sum(got.uncertain) == pytest.approx(1.0)
    assert got.level_shares[5] >= 8 * 8 / (W * H)  # at least the probable people
    assert got.level_shares[5] + got.uncertain[5] >= (16 * 16 + 16 * 16) / (W * H)  # all people + inner doubt
    plain = layers.map_shares(storage, media, pred, default_table(), ARGMAX, NO_BUFFERS)
    assert plain.level_shares[5] == pytest.approx(16 * 16 / (W * H)) and sum(plain.uncertain) == 0
    label = Label(mask, certified=True)
    record = layers.map_shares(storage, media, pred, default_table(), default_rule(), NO_BUFFERS, label)
    assert record.used == ARGMAX and record.rule == layers.LABEL_RULE and record.from_label
    assert sum(record.uncertain) == 0 and record.level_shares[5] == pytest.approx(16 * 16 / (W * H))


def test_landing_zones_from_plain_records_keep_off_people_and_doubt(stored):
    storage, media, _ = stored
    params = zones.make_params(max_level=2, radius_px=4, top_n=5)
    found = zones.media_zones(storage, media, default_table(), params, None, default_rule(), NO_BUFFERS)
    assert found["rule"] == default_rule().to_dict() and found["landing_zones"]
    assert not [z for z in found["landing_zones"] if near(z, PEOPLE) or near(z, DOUBT)]
    plain = zones.media_zones(storage, media, default_table(), params, None, ARGMAX, NO_BUFFERS)["landing_zones"]
    assert plain and not [z for z in plain if near(z, PEOPLE)]
    assert [z for z in plain if near(z, DOUBT)]  # argmax lands on the doubted grass: the rule keeps zones off it


def near(zone: dict, region: tuple[slice, slice], radius: int = 4) -> bool:
    """Whether a zone's centre is on ``region`` (rows, columns) or within ``radius`` px of it."""
    rows, cols = region
    r = radius
    return rows.start - r <= zone["y"] < rows.stop + r and cols.start - r <= zone["x"] < cols.stop + r
