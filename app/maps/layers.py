"""Derived images of a media: preview levels, colourised layers and raw data PNGs for the hover readout.

Risk layers are computed on request from the stored class mask and a table version (never stored), under
a decision rule (:mod:`app.risk.decision`): the conservative rule raises levels where the stored class
probabilities (1/4 resolution, uint8) say so; predictions made before probabilities were stored are shown
under argmax (``LayerKey.rule`` says which). Results are cached in memory by content (mask and probability
sha, table, rule, layer, size), which never goes stale.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from app.errors import Conflict
from app.imaging import decode_image
from app.maps import drawn
from app.maps.ground import buffer_radii
from app.maps.images import read_png, working_rgb
from app.maps.previews import EXTENSIONS, snap_size
from app.maps.records import StoredFrame, StoredLabel, StoredMedia, StoredPrediction
from app.ml.processing import fit_longest
from app.risk import render
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS
from app.risk.buffers import NONE as NO_BUFFERS
from app.risk.buffers import SafetyBuffers
from app.risk.decision import (
    ARGMAX,
    DecisionRule,
    dequantize_probs,
    quantize_probs,
)
from app.risk.maps import (
    fill_unlabelled,
    fold_class_shares,
    level_shares,
    uncertain_level_shares,
)
from app.risk.review import FLIP_WEIGHT, HIGH_WEIGHT, review_score
from app.risk.tables import RiskTable
from app.risk.taxonomy import IGNORE_INDEX, PERSON_CLASS_ID
from app.storage import Storage
from app.vocabulary import JobStatus

RULED = ("risk", "overlay", "risk-data")  # the layers a decision rule changes
OVERLAY_ALPHA = 0.5


@dataclass(frozen=True)
class LayerKey:
    """Everything a rendered layer depends on (all immutable content), so it can key a cache."""

    mask_sha: str
    confidence_sha: str
    image_sha: str
    image_ext: str
    mime: str
    width: int
    height: int
    table: RiskTable | None  # None for the layers no table changes (class, confidence)
    layer: str
    size: int | None
    probs_sha: str | None = None
    rule: DecisionRule = ARGMAX  # the rule the risk layers are drawn with (argmax without stored probabilities)
    buffers: tuple[tuple[int, float], ...] = ()  # safety buffers: (level, radius in full-resolution px)
    fill_sha: str | None = None  # the map of record is a label: its unlabelled pixels take this (prediction) mask
    partial: bool = False  # that label is not certified: the rule still decides the pixels it did not change


def layer_key(media: StoredMedia, pred: StoredPrediction | None, table: RiskTable | None, layer: str,
              size: int | None, rule: DecisionRule = ARGMAX, buffers: SafetyBuffers = NO_BUFFERS,
              label: StoredLabel | None = None) -> LayerKey:
    """What a layer of ``media`` is drawn from: the prediction, or the map of record ``label`` (an accepted
    correction: its classes, where it left pixels unlabelled the prediction's) for the class and risk layers;
    confidence is always the model's. A certified label is all record (no decision rule: a reviewed label is
    not a probability); otherwise its changed pixels are, and the rule decides the others (``partial``)."""
    if pred is None or pred.status != JobStatus.DONE:
        raise Conflict(f"media {media.id} has no finished prediction ({pred.status if pred else 'none'})")
    if pred.mask_sha256 is None:  # an orthomosaic's run keeps COGs (app.services.orthomosaics), not a mask
        raise Conflict(f"media {media.id} has no whole-image maps: an orthomosaic's layers are its tiles "
                       f"(/api/media/{media.id}/tiles/{{layer}}/{{z}}/{{x}}/{{y}}.png)")
    used, probs_sha = applied_rule(pred, rule) if layer in RULED else (ARGMAX, None)
    radii = buffer_radii(media, buffers) if layer in RULED else ()
    mask, fill, partial = pred.mask_sha256, None, False
    if label is not None and not layer.startswith("confidence"):
        mask, fill, partial = label.mask_sha256, pred.mask_sha256, not label.certified
        if label.certified:
            used, probs_sha = ARGMAX, None
    return LayerKey(mask, pred.confidence_sha256, media.sha256, EXTENSIONS[media.mime], media.mime,
                    media.width, media.height, table, layer, snap_size(media, size), probs_sha, used, radii,
                    fill, partial and probs_sha is not None)


def record_ids(storage: Storage, key: LayerKey) -> tuple[np.ndarray, np.ndarray | None]:
    """(the class ids a key's layers are drawn from, at its size; for a ``partial`` label the pixels it fixes:
    labelled and changed from the prediction, else None)."""
    ids = _sized(storage, "mask", key.mask_sha, key, cv2.INTER_NEAREST)
    if key.fill_sha is None:
        return ids, None
    pred = _sized(storage, "mask", key.fill_sha, key, cv2.INTER_NEAREST)
    fixed = (ids != IGNORE_INDEX) & (ids != pred) if key.partial else None
    return fill_unlabelled(ids, pred), fixed


def applied_rule(pred: StoredPrediction, rule: DecisionRule) -> tuple[DecisionRule, str | None]:
    """(the rule a prediction's risk maps are drawn with, the probabilities it needs): ``rule`` with the stored
    probabilities, or argmax and none for argmax itself and for predictions that stored none."""
    if rule.is_argmax or not pred.probs_sha256:
        return ARGMAX, None
    return rule, pred.probs_sha256


def key_levels(storage: Storage, key: LayerKey, ids: np.ndarray, fixed: np.ndarray | None = None) -> np.ndarray:
    """The risk levels of ``key``'s class map ``ids`` (any size of the media; not decided on the ``fixed`` pixels
    of a reviewed label): :func:`app.maps.drawn.levels` with the stored probabilities, the buffers' radii scaled
    from the media's width to this map's."""
    probs = decode_probs(storage.read("probs", key.probs_sha)) if key.probs_sha and not key.rule.is_argmax else None
    f = ids.shape[1] / key.width
    return drawn.levels(ids, probs, key.table, key.rule, {level: radius * f for level, radius in key.buffers}, fixed)


PROBS_MAX_SIDE = 512
"""Stored probabilities are area-averaged to at most this many cells on the long side (a whole-image run at
768x512 gives 192x128 logits, stored as they are; a tiled scale-aware run can give far more)."""


PROBS_ZLEVEL = 1
"""Deflate level of the stored probabilities: about 20 % larger than np.savez_compressed's level 6 in a third of
the time (docs/bench/inference.md); np.load reads either."""


def encode_probs(probs: np.ndarray) -> bytes:
    """(C, h, w) float probabilities as compressed uint8 ``.npz`` bytes (the stored form)."""
    c, h, w = probs.shape
    if max(h, w) > PROBS_MAX_SIDE:
        size = fit_longest(w, h, PROBS_MAX_SIDE)
        probs = np.stack([cv2.resize(np.ascontiguousarray(p), size, interpolation=cv2.INTER_AREA) for p in probs])
    buf = io.BytesIO()  # the archive np.savez_compressed writes, at PROBS_ZLEVEL
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=PROBS_ZLEVEL) as archive:
        with archive.open("probs.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array(f, quantize_probs(probs), allow_pickle=False)
    return buf.getvalue()


def decode_probs(data: bytes) -> np.ndarray:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return dequantize_probs(z["probs"])


def _fit(key: LayerKey) -> tuple[int, int]:
    return (key.width, key.height) if key.size is None else fit_longest(key.width, key.height, key.size)


def _sized(storage: Storage, kind: str, sha: str, key: LayerKey, interpolation: int) -> np.ndarray:
    arr = read_png(storage, kind, sha)
    w, h = _fit(key)
    return arr if (w, h) == (key.width, key.height) else cv2.resize(arr, (w, h), interpolation=interpolation)


def _base_image(storage: Storage, key: LayerKey) -> np.ndarray:
    if key.size is None:
        rgb = working_rgb(storage, key.image_sha, key.image_ext, key.width * key.height, key.image_sha)
    else:
        rgb = decode_image(storage.read("preview", f"{key.image_sha}_{key.size}"), key.image_sha,
                           max_pixels=key.width * key.height + 1)
    w, h = _fit(key)
    return rgb if rgb.shape[:2] == (h, w) else cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)


SHARES_SIZE = 1024  # level shares under a rule are counted on the map at this size (long side)


def map_shares(storage: Storage, media: StoredMedia, pred: StoredPrediction, table: RiskTable,
               rule: DecisionRule, buffers: SafetyBuffers = NO_BUFFERS, label: StoredLabel | None = None
               ) -> Shares:
    """The level shares of the risk map (of ``label`` when it is the map of record) under ``table``, ``rule``
    (argmax without stored probabilities) and safety ``buffers``, counted on the map at :data:`SHARES_SIZE`, as
    :class:`Shares`: uncertain shares by level, the people class share of that map's classes, ``used``: the rule
    applied. The viewer, the report and the timeline count with it, so they agree."""
    key = layer_key(media, pred, table, "risk-data", SHARES_SIZE, rule, buffers, label)
    shares, uncertain, person = _key_shares(storage, key)
    text = rule_text(pred, rule, label)  # what stands in for ``rule`` and why, as the report says it
    return Shares(shares, person, text, rule_name(text, rule), label is not None, uncertain, key.rule)


@lru_cache(maxsize=256)
def _key_shares(storage: Storage, key: LayerKey) -> tuple[tuple[float, ...], tuple[float, ...], float]:
    """(level shares, uncertain shares by level, people class share) of one risk map; cached by its content key
    (a report or a viewer asks again)."""
    ids, fixed = record_ids(storage, key)
    level_map = key_levels(storage, key, ids, fixed)
    labelled = int(np.count_nonzero(ids != IGNORE_INDEX))
    return (tuple(level_shares(level_map)), tuple(uncertain_level_shares(level_map)),
            int(np.count_nonzero(ids == PERSON_CLASS_ID)) / labelled if labelled else 0.0)


NO_PROBS = "argmax (no probabilities stored)"
UNREADABLE_MAP = "argmax (from the stored class shares: the stored map could not be read)"
LABEL_RULE = "accepted label (the reviewed classes, no decision rule)"
PARTIAL_LABEL_RULE = "accepted label where it changed the prediction; elsewhere {rule}"


def rule_text(pred: StoredPrediction, rule: DecisionRule, label: StoredLabel | None = None) -> str:
    """What the level shares of ``pred`` (or of the map of record ``label``) under ``rule`` are under, in words:
    the rule's label, or which argmax stands in for it and why."""
    if label is not None and (label.certified or rule.is_argmax or not pred.probs_sha256):
        return LABEL_RULE
    if label is not None:
        return PARTIAL_LABEL_RULE.format(rule=rule.label())
    if rule.is_argmax:
        return rule.label()
    return rule.label() if pred.probs_sha256 else NO_PROBS


def rule_name(text: str, rule: DecisionRule) -> str:
    """:func:`rule_text` in short, for listings: ``conservative v2`` for ``rule``'s label, a stand-in's own words."""
    return rule.short() if text == rule.label() else text


@dataclass(frozen=True)
class Shares:
    """A summary's level shares (0..5), person share and the rule they are under (:func:`rule_text`; in short
    :func:`rule_name`)."""

    level_shares: tuple[float, ...]
    person_share: float
    rule: str
    rule_name: str
    from_label: bool = False  # the map of record is an accepted label
    uncertain: tuple[float, ...] = (0.0,) * 6  # uncertain pixels' shares by the level they are treated as
    used: DecisionRule = ARGMAX  # the rule the map was drawn with


def summary_shares(storage: Storage, pred: StoredPrediction, table: RiskTable, rule: DecisionRule,
                   label: StoredLabel | None = None, buffers: SafetyBuffers = DEFAULT_BUFFERS) -> Shares:
    """Level and person shares of a done prediction for listings (the gallery): the viewer's figure at its default
    settings, :func:`map_shares` of the same map (the map of record ``label`` when given, the rule, the safety
    ``buffers``, counted at :data:`SHARES_SIZE`; cached by content, so a listing draws each map once per process);
    a map that cannot be read falls back to the stored class shares (argmax, no buffers) and says so in ``rule``."""
    try:
        return map_shares(storage, pred.media, pred, table, rule, buffers, label)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, cv2.error, Conflict):
        return _argmax_shares(pred, table, UNREADABLE_MAP)


def review_priority(storage: Storage, pred: StoredPrediction | None, table: RiskTable, rule: DecisionRule
                    ) -> dict | None:
    """The review priority of a done prediction (app/risk/review.py: its uncertainty weighted towards level 4-5
    and rule-flipped pixels, with the regions that drive it) from its stored probabilities under ``table`` and
    ``rule``; without probabilities, the domain check's mean uncertainty at neutral weight (``u / 3``: what the
    score is where no pixel is high or flipped; ``regions`` empty, ``basis`` says so). None: nothing to score."""
    if pred is None or pred.status != JobStatus.DONE:
        return None
    if pred.probs_sha256:
        try:
            return {**probs_review(storage, pred.probs_sha256, table, rule), "basis": "probabilities"}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # the domain score below
    u = (pred.domain or {}).get("score")
    if u is None:
        return None
    return {"score": round(u / (1.0 + HIGH_WEIGHT + FLIP_WEIGHT), 4), "uncertainty": round(u, 4),
            "high_share": None, "flip_share": None, "high_doubt": None, "regions": [],
            "basis": "mean uncertainty (no probabilities)"}


def frame_shares(storage: Storage, run_frames: list[StoredFrame], table: RiskTable, rule: DecisionRule,
                 buffers: SafetyBuffers = DEFAULT_BUFFERS) -> list[Shares]:
    """The level shares of each sampled frame's map in that run (the model's map, no label) as the frame's risk
    layer draws it with ``rule`` (where the frame stored its probabilities) and the safety ``buffers``
    (:func:`summary_shares`: the same map, so the timeline, the layer and the readout agree); cached per frame."""
    return [summary_shares(storage, f.frame_prediction, table, rule, None, buffers) for f in run_frames]


def _argmax_shares(pred: StoredPrediction, table: RiskTable, why: str) -> Shares:
    cls = pred.class_shares or []
    person = cls[PERSON_CLASS_ID] if len(cls) > PERSON_CLASS_ID else 0.0
    name = ARGMAX.short() if why == ARGMAX.label() else why
    return Shares(tuple(fold_class_shares(cls, table.levels)), person, why, name)


@lru_cache(maxsize=4096)
def probs_review(storage: Storage, probs_sha: str, table: RiskTable, rule: DecisionRule) -> dict:
    """The review priority (``ReviewScore.to_dict()``) of stored probabilities under ``table`` and ``rule``, from
    one decode; cached by (probabilities sha256, table, rule), so a gallery reads each file once."""
    return review_score(decode_probs(storage.read("probs", probs_sha)), table, rule).to_dict()


@lru_cache(maxsize=48)
def render_png(storage: Storage, key: LayerKey) -> bytes:
    """PNG bytes of one layer (colourised) or data kind ('classes' ids / 'confidence' 0..255 values)."""
    if key.layer in ("confidence", "confidence-data"):
        conf = _sized(storage, "confidence", key.confidence_sha, key, cv2.INTER_AREA)
        return render.encode_png(conf if key.layer == "confidence-data" else render.confidence_heatmap(conf / 255.0))
    ids, fixed = record_ids(storage, key)
    if key.layer == "classes-data":
        return render.encode_png(ids)
    if key.layer == "class":
        return render.encode_png(render.colorize_classes(ids))
    levels = key_levels(storage, key, ids, fixed)
    if key.layer == "risk-data":
        return render.encode_png(levels)
    risk = render.colorize_levels(levels)
    if key.layer == "risk":
        return render.encode_png(risk)
    return render.encode_png(render.overlay(_base_image(storage, key), risk, OVERLAY_ALPHA), flat=False)
