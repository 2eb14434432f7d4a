"""``groundrisk evaluate``: run a model over images with id labels and compute the paper's metrics.

Images are matched to labels by file stem (``images/001.jpg`` <-> ``labels/001.png``). Metrics are
computed at the label's resolution from one confusion matrix accumulated over all images, for the 24
classes and, folded through the risk table, for the 6 levels (see :mod:`app.risk.metrics` for the
rule on absent classes).

With a risk table and :class:`~app.risk.zone_params.ZoneParams`, landing zones are also proposed on each
predicted risk map and checked against the true one (:func:`app.risk.metrics.zone_hits`): ``landing_zones``
in the JSON gives the share of top-1 and top-5 zones that contain or touch a true pixel of level >= k,
with the offending classes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.imaging import ImageError, read_image, read_label
from app.ml.calibration import calibration_error, fit_temperature, nll, sample_pixels
from app.ml.cpu import cpu_info
from app.ml.segmenter import Segmenter
from app.prediction import plan_for
from app.risk.decision import ARGMAX, DecisionRule, apply_rule, tail_probabilities
from app.risk.maps import risk_map
from app.risk.metrics import (
    confusion_matrix,
    fold_confusion,
    over_predicted_share,
    summarize,
    under_predicted_share,
    zone_hits,
)
from app.risk.scale import GroundScale
from app.risk.tables import RiskTable
from app.risk.taxonomy import CLASS_NAMES, CLASSES, LEVELS, NUM_CLASSES, NUM_LEVELS
from app.risk.zone_params import ZoneParams
from app.risk.zones import find_zones, search_info

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


@dataclass
class EvalState:
    confusion: np.ndarray = field(default_factory=lambda: np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64))
    images: int = 0
    seconds: float = 0.0
    errors: list[str] = field(default_factory=list)
    zone_images: list[dict] = field(default_factory=list)  # per image: name, zone_hits(...) and search info
    zone_params: ZoneParams | None = None
    plans: list[dict] = field(default_factory=list)  # per image: the ScalePlan it ran with
    rule_confusions: dict[str, np.ndarray] = field(default_factory=dict)  # decision rule label -> level confusion


def find_pairs(images_dir: Path, labels_dir: Path, stems: Iterable[str] | None = None) -> list[tuple[Path, Path]]:
    """(image, label) pairs with the same stem; labels are ``STEM.png``. Images without a label are skipped."""
    wanted = set(stems) if stems is not None else None
    pairs = []
    for img in sorted(p for p in images_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
        if wanted is not None and img.stem not in wanted:
            continue
        lab = labels_dir / f"{img.stem}.png"
        if lab.exists():
            pairs.append((img, lab))
    return pairs


def evaluate(pairs: list[tuple[Path, Path]], segmenter: Segmenter,
             on_progress: Callable[[int, int, str, str | None], None] | None = None,
             table: RiskTable | None = None, zone_params: ZoneParams | None = None,
             scale_for: Callable[[Path, int, int], object] | None = None,
             rules: Iterable[DecisionRule] = ()) -> EvalState:
    """Accumulate the confusion matrix; a bad image or label is recorded in ``errors`` and skipped.

    With ``table`` and ``zone_params`` landing zones are proposed on each prediction and checked
    against the label (``scale_for(path, width, height)`` gives the image's ground scale, or None).
    With ``table`` and ``rules``, a risk-level confusion matrix per decision rule (``rule_confusions``).
    """
    state = EvalState(zone_params=zone_params if table is not None else None)
    rules = list(rules) if table is not None else []
    for i, (img_path, lab_path) in enumerate(pairs, 1):
        error = None
        try:
            image = read_image(img_path)
            label = read_label(lab_path, image.shape[:2])
            scale = scale_for(img_path, image.shape[1], image.shape[0]) if scale_for else None
            t0 = time.perf_counter()
            seg = segmenter.predict(image, plan_for(segmenter, image.shape[1], image.shape[0], scale))
            state.plans.append(seg.plan.to_dict())
            state.seconds += time.perf_counter() - t0
            state.confusion += confusion_matrix(label, seg.class_ids, NUM_CLASSES)
            state.images += 1
            if rules:
                _evaluate_rules(state, label, seg, table, rules)
            if state.zone_params is not None:
                _evaluate_zones(state, img_path, label, seg, table, scale)
        except ImageError as exc:
            error = str(exc)
            state.errors.append(error)
        if on_progress:
            on_progress(i, len(pairs), img_path.name, error)
    return state


def _evaluate_rules(state: EvalState, label: np.ndarray, seg, table: RiskTable, rules: list[DecisionRule]) -> None:
    truth, argmax = risk_map(label, table), risk_map(seg.class_ids, table)
    tails = tail_probabilities(seg.probs, table)
    for rule in rules:
        cm = state.rule_confusions.setdefault(rule.label(), np.zeros((NUM_LEVELS, NUM_LEVELS), dtype=np.int64))
        cm += confusion_matrix(truth, apply_rule(argmax, tails, rule), NUM_LEVELS)


CURVE_THRESHOLDS = (0.9, 0.7, 0.5, 0.4, 0.3, 0.25, 0.2, 0.15, 0.1, 0.05)


def decision_curve_rules() -> list[DecisionRule]:
    """The trade-off sweep: argmax, then one threshold t for levels 4 and 5 together, from cautious to bold."""
    return [ARGMAX] + [DecisionRule("sweep", 1, {4: t, 5: t}) for t in CURVE_THRESHOLDS]


def rule_report(state: EvalState, rules: Iterable[DecisionRule]) -> list[dict]:
    """Per rule: risk metrics, the safety figures and the cost in risk pixel accuracy against argmax."""
    rows = []
    for rule in rules:
        cm = state.rule_confusions.get(rule.label())
        if cm is None:
            continue
        risk = summarize(cm)
        rows.append({"rule": rule.to_dict(), "risk_acc": risk["acc"], "risk_miou": risk["miou"],
                     "high_risk_called_safe": under_predicted_share(cm, (4, 5), 1),
                     "people_called_safe": under_predicted_share(cm, (5,), 1),
                     "safe_called_high_risk": over_predicted_share(cm), "confusion": cm.tolist()})
    return rows


def _evaluate_zones(state: EvalState, img_path: Path, label: np.ndarray, seg, table: RiskTable,
                    scale: GroundScale | None) -> None:
    params = state.zone_params
    try:
        zones = find_zones(risk_map(seg.class_ids, table), params, scale, confidence=seg.confidence)
    except ValueError as exc:  # radius in metres without a ground scale
        state.zone_images.append({"image": img_path.name, "error": str(exc)})
        return
    hits = zone_hits(zones, risk_map(label, table), params.max_level, class_map=label)
    state.zone_images.append({"image": img_path.name, "zones": [z.to_dict() for z in zones], "hits": hits,
                              "search": search_info(params, label.shape, scale)})


def zone_report(state: EvalState) -> dict | None:
    """The ``landing_zones`` part of the metrics JSON: top-1/top-5 hit shares over all images."""
    if state.zone_params is None:
        return None
    done = [im for im in state.zone_images if "hits" in im]
    out: dict = {"k": state.zone_params.max_level, "images": len(done),
                 "images_without_zones": sum(1 for im in done if not im["zones"]),
                 "errors": [f"{im['image']}: {im['error']}" for im in state.zone_images if "error" in im]}
    for top in ("top1", "top5"):
        n = sum(im["hits"][top]["zones"] for im in done)
        hits = sum(im["hits"][top]["hits"] for im in done)
        out[top] = {"zones": n, "hits": hits, "share": hits / n if n else None}
    offending: dict[int, int] = {}
    for im in done:
        for row in im["hits"]["zones"]:
            for cid in row.get("class_ids", []):
                if 0 <= cid < NUM_CLASSES:
                    offending[cid] = offending.get(cid, 0) + 1
    out["offending_classes"] = [{"class_id": c, "name": CLASS_NAMES[c], "zones": n}
                                for c, n in sorted(offending.items(), key=lambda kv: (-kv[1], kv[0]))]
    out["search"] = done[0]["search"] if done else None
    out["per_image"] = [{"image": im["image"], "zones": len(im["zones"]), "top1_hit": im["hits"]["top1"]["hits"] > 0,
                         "top5_hits": im["hits"]["top5"]["hits"],
                         "offending": [{"rank": r["rank"], "levels": r["levels"], "class_ids": r["class_ids"]}
                                       for r in im["hits"]["zones"] if r["hit"]]} for im in done]
    return out


def scale_summary(plans: list[dict]) -> dict:
    """How the images were run: counts by plan status, capped plans, tiles in all, the working GSD range."""
    working = [p["working_gsd_cm"] for p in plans if p.get("working_gsd_cm") is not None]
    return {"status": {s: sum(p["status"] == s for p in plans) for s in sorted({p["status"] for p in plans})},
            "capped": sum(bool(p.get("capped")) for p in plans),
            "outside_validated_range": sum(p.get("in_validated_range") is False for p in plans),
            "tiles": sum(p["tiles"] for p in plans),
            "working_gsd_cm": [min(working), max(working)] if working else None}


def report(state: EvalState, table: RiskTable, segmenter: Segmenter) -> dict:
    """The metrics JSON: ``classes``, ``risk`` (with ``confusion``), ``images``, ``images_per_s``, ..."""
    risk_cm = fold_confusion(state.confusion, table.levels, NUM_LEVELS)
    classes = summarize(state.confusion)
    risk = summarize(risk_cm)
    return {
        "classes": {**classes, "names": list(CLASS_NAMES), "confusion": state.confusion.tolist()},
        "risk": {**risk, "confusion": risk_cm.tolist()},
        "person_iou": classes["per_class_iou"][CLASS_NAMES.index("person")],
        "high_risk_called_safe": under_predicted_share(risk_cm, (4, 5), 1),
        "people_called_safe": under_predicted_share(risk_cm, (5,), 1),
        "images": state.images,
        "images_per_s": state.images / state.seconds if state.seconds else None,
        "errors": state.errors,
        "model": {"name": segmenter.card.name, "version": segmenter.card.version, "sha256": segmenter.card.sha256,
                  "size_policy": segmenter.policy, "views": segmenter.views},
        "risk_table": {"name": table.name, "version": table.version},
        "scale": scale_summary(state.plans),
        "cpu": cpu_info(),
        **({"landing_zones": zones} if (zones := zone_report(state)) is not None else {}),
    }


def calibrate(pairs: list[tuple[Path, Path]], segmenter: Segmenter, per_image: int = 20000, seed: int = 0,
              on_progress: Callable[[int, int, str, str | None], None] | None = None) -> dict:
    """Fit the temperature on labelled pixels of ``pairs`` (raw logits at 1/4 resolution, ``per_image``
    random pixels each); the card's ``calibration`` section: temperature, ECE before and after, bins."""
    rng = np.random.default_rng(seed)
    xs, ys = [], []
    for i, (img_path, lab_path) in enumerate(pairs, 1):
        image = read_image(img_path)
        label = read_label(lab_path, image.shape[:2])
        x, y = sample_pixels(segmenter.logits(image), label, per_image, rng)
        xs.append(x)
        ys.append(y)
        if on_progress:
            on_progress(i, len(pairs), img_path.name, None)
    logits, labels = np.concatenate(xs), np.concatenate(ys)
    t = fit_temperature(logits, labels)
    before, after = calibration_error(logits, labels, 1.0), calibration_error(logits, labels, t)
    return {"temperature": round(t, 4), "ece_before": before["ece"], "ece_after": after["ece"],
            "nll_before": nll(logits, labels, 1.0), "nll_after": nll(logits, labels, t),
            "pixels": int(labels.size), "images": len(pairs), "model_sha256": segmenter.card.sha256,
            "method": "temperature scaling, NLL minimised over pixels sampled at the logits' 1/4 resolution",
            "bins_before": before["bins"], "bins_after": after["bins"]}


def cpu_headline(result: dict) -> dict:
    """The figures of a :func:`report` (plus its ``decision``, where measured) that may depend on the CPU's int8
    path, for a card's ``metrics_by_cpu`` (the model card states the measured figures per CPU kind)."""
    out = {"cpu": result["cpu"], "images": result["images"], "class_acc": result["classes"]["acc"],
           "class_miou": result["classes"]["miou"], "risk_miou": result["risk"]["miou"],
           "person_iou": result["person_iou"], "high_risk_called_safe": result["high_risk_called_safe"],
           "model_sha256": result["model"]["sha256"], "size_policy": result["model"]["size_policy"],
           "views": result["model"].get("views", "none")}  # metrics from before test-time views had none
    if "decision" in result:  # under the rule it names (cards measured before rule v2 hold v1's)
        rule = result["decision"]["rule"]
        out["rule"] = f"{rule['name']} v{rule['version']}"
        out["rule_high_risk_called_safe"] = result["decision"]["high_risk_called_safe"]
    return out


def write_plots(result: dict, out_dir: Path) -> list[Path]:
    from app.risk.plots import plot_confusion, plot_decision_curve, plot_iou_bars

    out_dir.mkdir(parents=True, exist_ok=True)
    level_names = [f"{lv.level} {lv.name}" for lv in LEVELS]
    curve = [plot_decision_curve(result["decision_curve"], out_dir / "decision_curve.png",
                                 f"Decision rule sweep ({result['model']['name']}, {result['images']} images)",
                                 result.get("decision"))] if result.get("decision_curve") else []
    return curve + [
        plot_confusion(np.array(result["risk"]["confusion"]), level_names, out_dir / "risk_confusion.png",
                       "Risk levels (row-normalised)"),
        plot_confusion(np.array(result["classes"]["confusion"]), list(CLASS_NAMES), out_dir / "class_confusion.png",
                       "Classes (row-normalised)"),
        plot_iou_bars(result["classes"]["per_class_iou"], list(CLASS_NAMES), out_dir / "class_iou.png",
                      f"Per-class IoU (mIoU {result['classes']['miou']:.3f})", [c.color for c in CLASSES]),
        plot_iou_bars(result["risk"]["per_class_iou"], level_names, out_dir / "risk_iou.png",
                      f"Per-level IoU (mIoU {result['risk']['miou']:.3f})", [lv.color for lv in LEVELS]),
    ]


def format_summary(result: dict) -> str:
    c, r = result["classes"], result["risk"]

    def f(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.4f}"

    lines = [
        f"images: {result['images']}  ({f(result['images_per_s'])} images/s)",
        f"{'':8s} {'acc':>8s} {'mIoU':>8s} {'F1':>8s} {'bal.acc':>8s}",
        f"{'classes':8s} {f(c['acc']):>8s} {f(c['miou']):>8s} {f(c['f1']):>8s} {f(c['bal_acc']):>8s}",
        f"{'risk':8s} {f(r['acc']):>8s} {f(r['miou']):>8s} {f(r['f1']):>8s} {f(r['bal_acc']):>8s}",
        f"person IoU: {f(result['person_iou'])}   true level 4/5 pixels predicted at level <= 1: "
        f"{f(result['high_risk_called_safe'])}",
        *([f"decision rule {d['rule']['label']}: risk acc {f(d['risk_acc'])}, level 4/5 called <= 1 "
           f"{f(d['high_risk_called_safe'])}, people {f(d['people_called_safe'])}"]
          if (d := result.get("decision")) else []),
    ]
    lz = result.get("landing_zones")
    if lz:
        lines.append(f"landing zones (k={lz['k']}): top-1 touching level >= k {f(lz['top1']['share'])}, "
                     f"top-5 {f(lz['top5']['share'])} ({lz['top5']['zones']} zones)")
    return "\n".join(lines)
