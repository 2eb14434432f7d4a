"""Does the map discriminate? Both sides of the safety trade-off on SDD val, for the map designs and thresholds.

For each val image the model runs once at default settings (cached under ``runs/discrimination/``); then each
*design* draws its map from the same probabilities (``app.risk.maps.drawn_levels``, as the product does):

- ``raised``: the rule before version 3: doubtful pixels raised to the hazard level and buffered as hazards;
- ``uncertain``: the shipped design: doubtful pixels marked *uncertain* (their own value), buffers grown around
  probable hazards only, zones on confidently safe ground (``P(level >= k) <= max_doubt``).

Figures per design, with the images' ground scale (``--gsd-cm``, SDD's median 1.79 cm/px at 1500 px, so
metric buffers) and without (pixel buffers):

- ``high_called_safe``: true level-4/5 pixels whose level under the rule is <= 1 (as ``groundrisk evaluate``
  measures it: before buffers);
- ``level5_ratio``: painted level-5 area over the true people area grown by the same buffers;
- ``safe_painted_high``: true level-0/1 ground outside the true hazards' own buffers painted level >= 4, and
  ``safe_uncertain_high``: painted uncertain treated as >= 4 (together: ``safe_false_alarm``);
- ``zone_found``: of the images whose *true* map (buffered) holds a zone under the product's zone rules, the
  share where the product finds one; ``zone_clear``: the share of the product's top zones clear in the truth
  (no true pixel of level >= k, buffers included, within the disc); ``zone_where_none``: zones proposed where
  the truth holds none;
- people (with a ground scale): the expected count (``app.risk.density.expected_people``) and the count of
  person regions of the argmax mask against the true regions, and both where the truth has no one;
  ``people_painted``: the true person regions that touch painted level 5 (a probable person or its buffer: the
  others are only *uncertain*, with no buffer around them).

Designs may also ask a probable person to be a component of some ground area (``--areas``, m²; smaller specks stay
uncertain and grow no buffer: ``app.risk.decision.decide``'s ``min_areas``; no shipped rule does).

    .venv/bin/python bench/discrimination.py [--data ../shared/data/sdd] [--limit N] [--model M.onnx]
        [--json docs/bench/discrimination.json] [--plot docs/bench/discrimination.png]
    .venv/bin/python bench/discrimination.py --footprint   # the person footprint constants from train labels
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.imaging import read_image, read_label  # noqa: E402
from app.maps.zones import make_params  # noqa: E402
from app.ml.cpu import cpu_info  # noqa: E402
from app.ml.segmenter import Segmenter  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS  # noqa: E402
from app.risk.decision import (  # noqa: E402
    DecisionRule,
    apply_rule,
    default_rule,
    dequantize_probs,
    effective_levels,
    parse_probable,
    quantize_probs,
    tail_probabilities,
    uncertain_mask,
)
from app.risk.density import MIN_PERSON_M2, count_people, expected_people  # noqa: E402
from app.risk.maps import buffer_levels, drawn_levels, risk_map  # noqa: E402
from app.risk.metrics import zone_hits  # noqa: E402
from app.risk.scale import GroundScale  # noqa: E402
from app.risk.tables import RiskTable, default_table  # noqa: E402
from app.risk.taxonomy import PERSON_CLASS_ID  # noqa: E402
from app.risk.zone_params import DEFAULT_MAX_DOUBT  # noqa: E402
from app.risk.zones import find_zones  # noqa: E402
from bench.outputs import ROOT, command_line, save, save_figure  # noqa: E402

SDD_GSD_CM = 1.792  # the model card's median SDD ground scale at 1500 px (docs/model/sdd_gsd.json)
RULE_THRESHOLDS = (0.02, 0.05, 0.1, 0.2, 0.3, 0.5)
DOUBTS = (0.05, 0.1, 0.2, 0.3, 0.5, None)
ZONE_RULE_THRESHOLDS = (0.05, 0.1)
PROBABLES = (None, 0.3, 0.5, 0.7)
PLOT_PROBABLE = 0.7  # the probable threshold whose threshold and doubt sweeps the plots show


@dataclass
class Design:
    """One way to draw the map: a rule (style and thresholds) and, for the zone search, a ``max_doubt``."""

    name: str
    rule: DecisionRule
    max_doubt: float | None
    zones: bool = True
    min_area: float | None = None  # ground area (m²) a probable person's component needs (None: no such check)

    @property
    def key(self) -> str:
        return (f"{self.name} t={self.rule.thresholds.get(5):g} probable={self.rule.probable} doubt={self.max_doubt}"
                f" area={self.min_area}")

    def min_areas(self, mpp: float | None) -> dict[int, float]:
        """Level -> pixels a probable hazard's component needs at scale ``mpp`` (None: the scale the pixel buffers
        imply), for :func:`app.risk.decision.decide`."""
        return {5: DEFAULT_BUFFERS.area_px(self.min_area, mpp)} if self.min_area else {}


@dataclass
class Tally:
    """Pixel and image counts of one design over the images (``row`` turns them into shares)."""

    high: int = 0
    high_safe: int = 0
    painted5: int = 0
    true5_grown: int = 0
    safe: int = 0
    safe_high: int = 0
    safe_uncertain: int = 0
    truth_zone: int = 0
    found_where_truth: int = 0
    found: int = 0
    top_clear: int = 0
    zone_where_none: int = 0
    images: int = 0
    people_true: int = 0
    people_painted: int = 0
    people_expected: float = 0.0
    people_regions: int = 0
    empty_images: int = 0
    expected_where_none: float = 0.0
    regions_where_none: int = 0
    per_image: list = field(default_factory=list)

    def row(self) -> dict:
        def ratio(a: float, b: float) -> float | None:
            return a / b if b else None
        return {"images": self.images, "high_called_safe": ratio(self.high_safe, self.high),
                "level5_ratio": ratio(self.painted5, self.true5_grown),
                "safe_painted_high": ratio(self.safe_high, self.safe),
                "safe_uncertain_high": ratio(self.safe_uncertain, self.safe),
                "safe_false_alarm": ratio(self.safe_high + self.safe_uncertain, self.safe),
                "truth_zone_images": self.truth_zone, "zone_found": ratio(self.found_where_truth, self.truth_zone),
                "zone_clear": ratio(self.top_clear, self.found), "zones_proposed": self.found,
                "zone_where_none": self.zone_where_none,
                "people_true": self.people_true, "people_painted": self.people_painted,
                "people_expected": round(self.people_expected, 2),
                "people_regions": self.people_regions, "images_without_people": self.empty_images,
                "expected_where_none": round(self.expected_where_none, 2),
                "regions_where_none": self.regions_where_none}


def designs(quick: bool = False, thresholds: tuple[float, ...] = RULE_THRESHOLDS,
            probables: tuple[float | None, ...] = None, doubts: tuple[float | None, ...] = DOUBTS,
            areas: tuple[float | None, ...] = (None,)) -> list[Design]:
    """The designs measured: today's raising rule and the uncertain rule over the threshold, probable, doubt and
    probable-person area sweeps (zone searches, the costly part, on a subset); ``quick``: today's rule, the
    shipped one and the uncertain rule without a probable threshold, area or doubt check, all at t = 0.05."""
    base = default_rule()
    if quick:
        t = {4: 0.05, 5: 0.05}
        return [Design("raised", DecisionRule(base.name, base.version, t), None),
                Design("uncertain", DecisionRule(base.name, base.version, t, style="uncertain"), None),
                Design("shipped", base, DEFAULT_MAX_DOUBT)]
    out = []
    for t in thresholds:
        out.append(Design("raised", DecisionRule(base.name, base.version, {4: t, 5: t}), None, zones=t == 0.05))
        for p in probables or PROBABLES:
            rule = DecisionRule(base.name, base.version, {4: t, 5: t}, style="uncertain", probable=p)
            for a in areas:
                if t in ZONE_RULE_THRESHOLDS:
                    out += [Design("uncertain", rule, d, min_area=a) for d in doubts]
                else:
                    out.append(Design("uncertain", rule, None, zones=False, min_area=a))
    return out


def predictions(seg: Segmenter, data: Path, stems: list[str], gsd_m: float | None, cache: Path):
    """(stem, label, class ids, confidence uint8, probabilities) per image; the model's outputs are cached by
    model sha256, plan and stem (the probabilities quantised to uint8 as the server stores them)."""
    for stem in stems:
        image = read_image(data / "images" / f"{stem}.jpg")
        label = read_label(data / "labels" / f"{stem}.png", image.shape[:2])
        plan = seg.plan(image.shape[1], image.shape[0], gsd_m, "bench" if gsd_m else None)
        key = hashlib.sha256(json.dumps([seg.card.sha256, plan.to_dict(), stem], sort_keys=True).encode())
        path = cache / f"{stem}-{key.hexdigest()[:16]}.npz"
        if not path.exists():
            out = seg.predict(image, plan)
            conf = np.clip(out.confidence * 255 + 0.5, 0, 255).astype(np.uint8)
            tmp = path.with_suffix(".tmp.npz")
            np.savez_compressed(tmp, ids=out.class_ids, conf=conf, probs=quantize_probs(out.probs))
            tmp.replace(path)
        with np.load(path) as z:
            yield stem, label, z["ids"], z["conf"], dequantize_probs(z["probs"])


@dataclass
class Truth:
    """What one image's labels give every design (computed once per image and scale)."""

    truth: np.ndarray
    valid: np.ndarray
    high: np.ndarray
    grown: np.ndarray
    safe: np.ndarray
    people: int | None
    regions: np.ndarray | None  # the true person regions counted in ``people``: 1..n, 0 elsewhere
    has_zone: bool | None = None


def person_regions(label: np.ndarray, mpp: float) -> np.ndarray:
    """(H, W) int32: the label's 8-connected person regions of at least MIN_PERSON_M2 as 1..n, 0 elsewhere
    (those :func:`app.risk.density.count_people` counts)."""
    _, regions, stats, _ = cv2.connectedComponentsWithStats((label == PERSON_CLASS_ID).view(np.uint8), connectivity=8)
    small = stats[:, cv2.CC_STAT_AREA] < max(1, int(np.ceil(MIN_PERSON_M2 / mpp ** 2)))
    small[0] = True
    kept = np.cumsum(~small) * ~small  # the kept regions renumbered 1..n
    return kept[regions].astype(np.int32)


def truth_of(label: np.ndarray, table: RiskTable, radii: dict[int, float], mpp: float | None) -> Truth:
    truth = risk_map(label, table)
    valid = truth != 255
    grown = buffer_levels(truth, radii)
    regions = person_regions(label, mpp) if mpp else None
    return Truth(truth, valid, valid & (truth >= 4) & (truth <= 5), grown, valid & (grown <= 1),
                 int(regions.max()) if regions is not None else None, regions)


def measure(t: Tally, tr: Truth, ids: np.ndarray, conf: np.ndarray, probs: np.ndarray, table: RiskTable,
            design: Design, scale: GroundScale | None) -> None:
    """Add one image to ``t`` (``tr``: its truth at this scale; its ``has_zone`` is filled on first use)."""
    mpp = scale.metres_per_pixel if scale else None
    tails = tail_probabilities(probs, table)
    drawn = drawn_levels(ids, table, tails, design.rule, DEFAULT_BUFFERS.radii_px(mpp),
                         min_areas=design.min_areas(mpp))
    called = apply_rule(risk_map(ids, table), tails, design.rule)  # the rule's levels before buffers
    t.high += int(tr.high.sum())
    t.high_safe += int((tr.high & (called <= 1)).sum())
    t.true5_grown += int((tr.grown == 5).sum())
    t.painted5 += int((tr.valid & (drawn == 5)).sum())
    t.safe += int(tr.safe.sum())
    t.safe_high += int((tr.safe & (drawn >= 4) & (drawn <= 5)).sum())
    t.safe_uncertain += int((tr.safe & uncertain_mask(drawn) & (effective_levels(drawn) >= 4)).sum())
    t.images += 1
    if tr.people is not None:
        expected = expected_people(probs[PERSON_CLASS_ID], ids.shape, mpp).expected
        regions = count_people(ids, mpp).people
        t.people_true += tr.people
        t.people_painted += int(np.count_nonzero(np.unique(tr.regions[drawn == 5])))  # inside painted level 5
        t.people_expected += expected
        t.people_regions += regions
        if tr.people == 0:
            t.empty_images += 1
            t.expected_where_none += expected
            t.regions_where_none += regions
    if not design.zones:
        return
    params = replace(make_params(2, None, None, None, 5, scale), max_doubt=design.max_doubt)
    if tr.has_zone is None:
        tr.has_zone = bool(find_zones(tr.grown, replace(params, top_n=1), scale))
    zones = find_zones(drawn, params, scale, confidence=conf, doubt=tails[params.max_level])
    t.truth_zone += int(tr.has_zone)
    if zones:
        t.found += 1
        t.found_where_truth += int(tr.has_zone)
        t.zone_where_none += int(not tr.has_zone)
        t.top_clear += int(zone_hits(zones[:1], tr.grown, params.max_level)["top1"]["hits"] == 0)


def run(model: Path, data: Path, limit: int | None, threads: int | None, split: str = "val",
        gsd_cm: float = SDD_GSD_CM, quick: bool = False, sweep: dict | None = None) -> dict:
    seg = Segmenter.from_path(model, threads=threads)
    table = default_table()
    stems = (data / f"{split}.txt").read_text().split()[:limit]
    cache = ROOT / "runs" / "discrimination"
    cache.mkdir(parents=True, exist_ok=True)
    rows = []
    for mode, gsd in (("gsd", gsd_cm / 100), ("no-gsd", None)):
        tallies = {d.key: (d, Tally()) for d in designs(quick, **(sweep or {}))}
        for stem, label, ids, conf, probs in predictions(seg, data, stems, gsd, cache):
            scale = GroundScale(gsd * 1500 / label.shape[1], "bench") if gsd else None
            mpp = scale.metres_per_pixel if scale else None
            tr = truth_of(label, table, DEFAULT_BUFFERS.radii_px(mpp), mpp)
            for d, t in tallies.values():
                measure(t, tr, ids, conf, probs, table, d, scale)
            print(f"{mode} {stem}", flush=True)
        for d, t in tallies.values():
            rows.append({"mode": mode, "design": d.name, "threshold": d.rule.thresholds[5],
                         "probable": d.rule.to_dict()["probable"], "min_area_m2": d.min_area, "max_doubt": d.max_doubt,
                         "zones": d.zones, **t.row()})
    return {"model": {"name": seg.card.name, "version": seg.card.version, "sha256": seg.card.sha256},
            "split": split, "images": len(stems), "gsd_cm": gsd_cm, "buffers": DEFAULT_BUFFERS.to_dict(gsd_cm / 100),
            "cpu": cpu_info(), "rows": rows}


def footprint(data: Path, split: str = "train", gsd_cm: float = SDD_GSD_CM) -> dict:
    """Per image with people: labelled person area / person regions (>= MIN_PERSON_M2) at ``gsd_cm``; its
    median and 10th / 90th percentiles are :data:`app.risk.density.PERSON_FOOTPRINT_M2` and its range."""
    mpp = gsd_cm / 100
    per = []
    for stem in (data / f"{split}.txt").read_text().split():
        label = cv2.imread(str(data / "labels" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        n = count_people(label, mpp).people
        if n:
            per.append(float((label == PERSON_CLASS_ID).sum()) * mpp ** 2 / n)
    p10, p50, p90 = np.percentile(per, [10, 50, 90])
    return {"split": split, "images_with_people": len(per), "min_person_m2": MIN_PERSON_M2,
            "area_per_person_m2": {"p10": round(p10, 2), "median": round(p50, 2), "p90": round(p90, 2)}}


def plot(result: dict, path: Path) -> Path:
    """Three figures: the two errors against the rule threshold (``path``), against the probable threshold at
    t = 0.05 (``*_probable.png``) and the zones against max_doubt (``*_zones.png``); the shipped point starred."""
    from app.risk.plots import pyplot

    plt = pyplot()
    shipped, rows = default_rule(), result["rows"]

    def pick(mode: str, **kv) -> list[dict]:
        return [r for r in rows if r["mode"] == mode and all(r.get(k) == v for k, v in kv.items())]

    def star(ax, mode: str, x: str, y) -> None:
        for r in pick(mode, design="uncertain", threshold=shipped.thresholds[5],
                      probable=shipped.to_dict()["probable"], max_doubt=DEFAULT_MAX_DOUBT):
            ax.plot([r[x] * (100 if x != "max_doubt" else 1)], [y(r)], "r*", ms=14, label="shipped")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, mode in zip(axes, ("gsd", "no-gsd")):
        for label, kv in (("raised (v2)", {"design": "raised"}),
                          ("uncertain, probable = argmax", {"design": "uncertain", "probable": None}),
                          (f"uncertain, probable {PLOT_PROBABLE}", {"design": "uncertain", "probable": PLOT_PROBABLE})):
            pts = sorted({r["threshold"]: r for r in pick(mode, **kv)}.values(), key=lambda r: r["threshold"])
            ax.plot([100 * r["high_called_safe"] for r in pts], [100 * r["safe_false_alarm"] for r in pts],
                    marker="o", label=label)
            for r in pts:
                ax.annotate(f"t={r['threshold']:g}", (100 * r["high_called_safe"], 100 * r["safe_false_alarm"]),
                            fontsize=7)
        star(ax, mode, "high_called_safe", lambda r: 100 * r["safe_false_alarm"])
        ax.axvline(1.0, color="grey", ls=":")
        ax.axhline(2.0, color="grey", ls=":")
        ax.set_xlabel("true level 4/5 called <= 1 (%)")
        ax.set_ylabel("true safe ground off true buffers painted >= 4 or uncertain >= 4 (%)")
        ax.set_yscale("log")
        ax.set_title(f"{mode}: the two errors against the rule threshold t")
        ax.legend(fontsize=7)
    save_figure(fig, path)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, mode in zip(axes, ("gsd", "no-gsd")):
        at_t = pick(mode, design="uncertain", threshold=shipped.thresholds[5])
        one = sorted({r["probable"]: r for r in at_t if isinstance(r["probable"], float)}.values(),
                     key=lambda r: r["probable"])
        level5 = shipped.probable_at(5)  # the per-level series: level 4's own value, level 5 at the shipped one
        per = sorted({r["probable"]["4"]: r for r in at_t if isinstance(r["probable"], dict)
                      and set(r["probable"]) == {"4", "5"} and r["probable"]["5"] == level5}.values(),
                     key=lambda r: r["probable"]["4"])
        twin = ax.twinx()
        for pts, ps, how in ((one, [r["probable"] for r in one], "both levels"),
                             (per, [r["probable"]["4"] for r in per], "level 4 only")):
            if not pts and how == "level 4 only":  # the one-value series is drawn even when empty (the legend)
                continue
            one_value = how == "both levels"  # the per-level series is dashed, its legend entry drawn once below
            ls = "-" if one_value else "--"
            ax.plot(ps, [100 * r["safe_painted_high"] for r in pts], marker="o", ls=ls, color="C0",
                    label="safe ground painted >= 4 (%)" if one_value else None)
            ax.plot(ps, [100 * r["safe_uncertain_high"] for r in pts], marker="s", ls=ls, color="C1",
                    label="... uncertain >= 4 (%)" if one_value else None)
            twin.plot(ps, [r["level5_ratio"] for r in pts], marker="x", ls=ls, color="green",
                      label="painted level 5 / true people grown (right)" if one_value else None)
            if not one_value:
                ax.plot([], [], ls="--", color="grey", label=f"dashed: level 4's own probable, level 5 at {level5}")
        ax.axhline(2.0, color="grey", ls=":")
        ax.set_ylabel("% of true safe ground off the true buffers")
        twin.axhline(1.5, color="green", ls=":")
        twin.set_ylabel("painted level-5 area / true people area grown")
        twin.legend(fontsize=7, loc="upper center")
        ax.set_xlabel(f"probable: P(level >= L) an argmax hazard needs (t = {shipped.thresholds[5]:g})")
        ax.set_title(f"{mode}: what grows buffers")
        ax.legend(fontsize=7)
    save_figure(fig, path.with_name(path.stem + "_probable.png"))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, mode in zip(axes, ("gsd", "no-gsd")):
        pts = sorted((r for r in pick(mode, design="uncertain", threshold=shipped.thresholds[5],
                                      probable=PLOT_PROBABLE) if r["max_doubt"] is not None
                      and r["zone_found"] is not None), key=lambda r: r["max_doubt"])
        ax.plot([r["max_doubt"] for r in pts], [100 * r["zone_found"] for r in pts], marker="o",
                label="zone found where the truth has one")
        ax.plot([r["max_doubt"] for r in pts], [100 * (r["zone_clear"] or 0) for r in pts], marker="x", ls="--",
                label="top zone clear in the truth")
        ax.axhline(80, color="grey", ls=":")
        ax.axhline(95, color="grey", ls=":")
        ax.set_xlabel(f"max_doubt: largest P(level >= k) a zone pixel may have (probable {PLOT_PROBABLE})")
        ax.set_ylabel("%")
        n = pts[0]["truth_zone_images"] if pts else 0
        ax.set_title(f"{mode}: landing zones ({n} images whose truth holds one)")
        ax.legend(fontsize=7)
    save_figure(fig, path.with_name(path.stem + "_zones.png"))
    return path


def print_rows(result: dict) -> None:
    def pct(v: float | None) -> str:
        return "   -  " if v is None else f"{100 * v:6.2f}"
    print("mode    design     t    prob  area  doubt | 4/5 safe | L5 ratio | safe>=4 | unc>=4 | zone found | clear | "
          "people true/painted/exp/regions | where none exp/regions")
    for r in result["rows"]:
        print(f"{r['mode']:7s} {r['design']:9s} {r['threshold']:5.2f} {r['probable']!s:4s} {r.get('min_area_m2')!s:5s}"
              f" {r['max_doubt']!s:5s} |"
              f"  {pct(r['high_called_safe'])}"
              f" | {r['level5_ratio'] or 0:8.2f} | {pct(r['safe_painted_high'])} | {pct(r['safe_uncertain_high'])} |"
              f" {pct(r['zone_found'])} ({r['truth_zone_images']:2d}) | {pct(r['zone_clear'])} | "
              f"{r['people_true']:4d} / {r['people_painted']:4d} / {r['people_expected']:7.1f} / "
              f"{r['people_regions']:4d} | "
              f"{r['expected_where_none']:6.1f} / {r['regions_where_none']:3d}")


def _maybe(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def probable_arg(text: str) -> float | dict[int, float] | None:
    """A ``--probables`` value: ``none``, one number, or a per-level JSON mapping such as ``{"4":0.5,"5":0.8}``
    (``app.risk.decision.parse_probable`` checks it)."""
    try:
        return parse_probable(None if text.lower() == "none" else json.loads(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=None, help="ONNX model (default: the shipped default)")
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "sdd")
    ap.add_argument("--split", default="val")
    ap.add_argument("--limit", type=int, default=None, help="first N images of the split")
    ap.add_argument("--gsd-cm", type=float, default=SDD_GSD_CM)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--footprint", action="store_true", help="print the person footprint figures and exit")
    ap.add_argument("--quick", action="store_true", help="three designs only (today's, the shipped one, no checks)")
    ap.add_argument("--thresholds", type=float, nargs="+", help="rule thresholds t (levels 4 and 5) to sweep")
    ap.add_argument("--probables", type=probable_arg, nargs="+",
                    help="probable thresholds to sweep: a number, a per-level JSON mapping '{\"4\":0.5,\"5\":0.8}', "
                         "or 'none' (argmax)")
    ap.add_argument("--doubts", type=_maybe, nargs="+", help="zone max_doubt values to sweep ('none': no check)")
    ap.add_argument("--areas", type=_maybe, nargs="+",
                    help="ground areas (m²) a probable person's component needs, to sweep ('none': no check)")
    ap.add_argument("--json")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    if args.footprint:
        print(json.dumps(footprint(args.data, gsd_cm=args.gsd_cm), indent=1))
        return 0
    sweep = {k: tuple(v) for k, v in (("thresholds", args.thresholds), ("probables", args.probables),
                                       ("doubts", args.doubts), ("areas", args.areas)) if v}
    result = run(resolve_model(args.model), args.data, args.limit, args.threads, args.split, args.gsd_cm, args.quick,
                 sweep)
    print_rows(result)
    save(result, args.json, args.plot, plot, command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
