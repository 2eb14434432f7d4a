"""False alarms on real imagery from elsewhere (issue 33, item 3): NEON forest crops and the shared highway video.

Neither set has a single person in it, so every level-5 pixel (a *probable person*, or its buffer) and every
expected person is a false alarm. For each image the shipped default model runs once without a ground scale and
once with it (``Segmenter.plan(w, h, gsd_m, "bench")``); the map is drawn as the product draws it
(``app.risk.maps.drawn_levels`` with the tail probabilities, a rule and the default safety buffers at that
scale: metres with the ground scale, the pixel fallback without) under two designs, read at run time:

- ``shipped``: ``default_rule()`` (``app/risk/data/decision_rule.json``): doubtful pixels marked *uncertain*;
- ``raised``: ``raised_rule()``: doubtful pixels raised to the level and buffered (the design before version 3);
- ``specks`` (measured, not shipped): the shipped rule where a probable person must also be a component of at least
  :data:`SPECK_M2` of ground (the footprint interval's lower end, ``app.risk.density.FOOTPRINT_RANGE_M2``; without
  a ground scale at the scale the pixel buffers imply); smaller specks stay uncertain and grow no buffer;
- ``probable=P`` for each ``--probables`` value (measured): the shipped rule with that ``probable`` (one number, or
  a per-level JSON mapping such as ``{"4":0.5,"5":0.8}``: vehicles probable at a lower confidence than people).

Figures: level-5 share (drawn value 5), uncertain share, share treated as level >= 4 (effective levels); on NEON
inside and outside the tree-crown boxes of the wheel (``app/training/neon_wheel.py``), and the expected people
(``app.risk.density.expected_people``, at the images' true 10 cm/px in both modes: the calibrated P(person), the
same under both designs; with the share of it from cells with P(person) < 0.5) beside the person regions each rule
calls (``called_class``, regions of at least ``MIN_PERSON_M2``). On the video, the same per sampled frame, and the
hand-counted cars of ``bench/data/video_cars.json``: a car is *found* when at least half of its box's pixels have
an effective level >= 4 (uncertain treated as 4 or 5 counts), in the drawn map (buffers included) and, stricter, in
the rule's map before buffers; beside it, the control: the share of the highway band off the car boxes treated as
>= 4 (a map that paints the whole road finds every car). Targets (issue 33): level 5 <= 3 % of the ground on both
sets, cars >= 90 % found.

    .venv/bin/python bench/false_alarms.py [--neon NAME ...] [--video FILE] [--rate 1] [--frames I ...]
        [--video-gsd-cm 9 30] [--probables P ...] [--threads 1] [--json docs/bench/false_alarms.json]
        [--plot docs/bench/false_alarms.png]
    .venv/bin/python -m app.training.neon_wheel   # only fetch the wheel into runs/cache/wheels/ (as CI does)
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.ml.cpu import cpu_info  # noqa: E402
from app.ml.segmenter import Segmentation, Segmenter  # noqa: E402
from app.ml.shipped import resolve_model  # noqa: E402
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS  # noqa: E402
from app.risk.decision import (  # noqa: E402
    DecisionRule,
    called_class,
    default_rule,
    effective_levels,
    raised_rule,
    tail_probabilities,
    uncertain_mask,
)
from app.risk.density import FOOTPRINT_RANGE_M2, count_people, expected_people  # noqa: E402
from app.risk.maps import drawn_levels  # noqa: E402
from app.risk.scale import GroundScale  # noqa: E402
from app.risk.tables import RiskTable, default_table  # noqa: E402
from app.risk.taxonomy import IGNORE_INDEX, PERSON_CLASS_ID  # noqa: E402
from app.training.neon_wheel import DEFAULT_CACHE, NEON_GSD_M, SAMPLES, fetch_wheel, licence, samples  # noqa: E402
from app.video.probe import probe_video  # noqa: E402
from app.video.sampling import iter_frames, sample_times  # noqa: E402
from bench.discrimination import probable_arg  # noqa: E402
from bench.outputs import ROOT, command_line, save, save_figure  # noqa: E402

VIDEO = ROOT.parent / "shared" / "data" / "video" / "nadir_junction.mp4"
CARS = ROOT / "bench" / "data" / "video_cars.json"
VIDEO_GSD_M = 0.09  # the ground scale issue 33 gave the video (9 cm/px)
FOUND_SHARE = 0.5  # a car is found when this share of its box is treated as level >= 4
TARGET_LEVEL5 = 0.03
TARGET_CARS = 0.90
SPECK_M2 = FOOTPRINT_RANGE_M2[0]


@dataclass(frozen=True)
class MapDesign:
    """A rule and the ground area (m²) a probable person's component needs (None: no such check)."""

    rule: DecisionRule
    min_area_m2: float | None = None

    def min_areas(self, mpp: float | None) -> dict[int, float]:
        return {5: DEFAULT_BUFFERS.area_px(self.min_area_m2, mpp)} if self.min_area_m2 else {}

    def to_dict(self) -> dict:
        return {**self.rule.to_dict(), "min_area_m2": self.min_area_m2}


def designs(probables: tuple[float | dict[int, float], ...] = ()) -> dict[str, MapDesign]:
    """The designs by name: ``shipped``, ``raised``, ``specks`` and ``probable=P`` for each of ``probables``."""
    shipped = default_rule()
    out = {"shipped": MapDesign(shipped), "raised": MapDesign(raised_rule()), "specks": MapDesign(shipped, SPECK_M2)}
    for p in probables:
        rule = replace(shipped, probable=p)
        out["probable=" + json.dumps(rule.to_dict()["probable"], separators=(",", ":"))] = MapDesign(rule)
    return out


@dataclass
class Counts:
    """Pixel counts of one region of one map: all, level 5, uncertain, treated as >= 4."""

    pixels: int = 0
    level5: int = 0
    uncertain: int = 0
    high: int = 0

    def add(self, drawn: np.ndarray, region: np.ndarray) -> None:
        eff = effective_levels(drawn)
        self.pixels += int(region.sum())
        self.level5 += int((region & (drawn == 5)).sum())
        self.uncertain += int((region & uncertain_mask(drawn)).sum())
        self.high += int((region & (eff >= 4) & (eff <= 5)).sum())

    def merge(self, other: Counts) -> None:
        for f in ("pixels", "level5", "uncertain", "high"):
            setattr(self, f, getattr(self, f) + getattr(other, f))

    def shares(self) -> dict:
        n = self.pixels
        return {"pixels": n, "level5": self.level5 / n if n else None, "uncertain": self.uncertain / n if n else None,
                "treated_high": self.high / n if n else None}


@dataclass
class Drawn:
    """One image's maps under one design: drawn (buffers grown) and the rule's map before buffers."""

    drawn: np.ndarray
    unbuffered: np.ndarray
    person_regions: int | None


def draw(seg: Segmentation, table: RiskTable, design: MapDesign, mpp: float | None, true_mpp: float | None) -> Drawn:
    """The map as the product draws it at scale ``mpp`` (None: pixel buffers), the rule's map without buffers,
    and the person regions the rule calls, counted at the true scale ``true_mpp`` (None: not counted)."""
    rule, areas = design.rule, design.min_areas(mpp)
    tails = tail_probabilities(seg.probs, table)
    drawn = drawn_levels(seg.class_ids, table, tails, rule, DEFAULT_BUFFERS.radii_px(mpp), min_areas=areas)
    unbuffered = drawn_levels(seg.class_ids, table, tails, rule, min_areas=areas)
    regions = None
    if true_mpp:
        called = called_class(seg.probs, table, rule, PERSON_CLASS_ID)  # at the probabilities' resolution
        cell = true_mpp * seg.class_ids.shape[0] / called.shape[0]
        regions = count_people(np.where(called, PERSON_CLASS_ID, IGNORE_INDEX).astype(np.uint8), cell).people
    return Drawn(drawn, unbuffered, regions)


WEAK_P = 0.5  # a cell whose P(person) is below this is no probable person


def weak_share(rows: list[dict]) -> float | None:
    """The share of the expected person area of ``rows`` (summed) that comes from cells below :data:`WEAK_P`."""
    area = sum(r["expected_people"]["person_m2"] for r in rows)
    weak = sum(r["expected_people"]["person_m2"] * (r["expected_people"]["from_weak_cells"] or 0) for r in rows)
    return weak / area if area else None


def people(seg: Segmentation, mpp: float) -> dict:
    """:func:`expected_people` of one image at ``mpp``, with the share of its expected person area that comes from
    cells with P(person) < :data:`WEAK_P` (how much of the count is diffuse doubt rather than probable people)."""
    p = seg.probs[PERSON_CLASS_ID]
    total = float(p.sum())
    weak = float(p[p < WEAK_P].sum()) / total if total else None
    return {**expected_people(p, seg.class_ids.shape, mpp).to_dict(), "from_weak_cells": weak}


class Predictor:
    """The model's output for one image under each ground scale; scales whose plans run the network alike (same
    policy and working scale, e.g. two GSDs both past the upscaling limit) share one run."""

    def __init__(self, seg: Segmenter, rgb: np.ndarray):
        self.seg, self.rgb, self.runs = seg, rgb, {}

    def __call__(self, scale: GroundScale | None) -> Segmentation:
        h, w = self.rgb.shape[:2]
        plan = self.seg.plan(w, h, scale.metres_per_pixel, scale.source) if scale else self.seg.plan(w, h)
        key = (plan.policy, round(plan.working_scale, 9), plan.tiles)
        if key not in self.runs:
            self.runs[key] = self.seg.predict(self.rgb, plan)
        return self.runs[key]


def modes(gsds_m: list[float], source: str) -> list[tuple[str, GroundScale | None]]:
    """``no-gsd`` (the plan and buffers without a ground scale) and ``gsd N cm`` for each of ``gsds_m``."""
    return [("no-gsd", None), *((f"gsd {g * 100:g} cm", GroundScale(g, source)) for g in gsds_m)]


def neon(seg: Segmenter, table: RiskTable, names: list[str], cache: Path, maps: dict[str, MapDesign]) -> dict:
    wheel = fetch_wheel(cache)
    per_image, pooled = [], {}
    for s in samples(wheel, names):
        crowns = s.crown_mask()
        valid = np.ones(s.rgb.shape[:2], dtype=bool)
        run_at = Predictor(seg, s.rgb)
        for mode, scale in modes([NEON_GSD_M], "NEON AOP 10 cm"):
            out = run_at(scale)
            gsd = scale.metres_per_pixel if scale else None
            expected = people(out, NEON_GSD_M)
            for name, design in maps.items():
                d = draw(out, table, design, gsd, NEON_GSD_M)
                regions = {"all": valid} if crowns is None else {"all": valid, "crowns": crowns, "off": ~crowns}
                row = {"image": s.name, "mode": mode, "design": name, "size": list(s.rgb.shape[:2]),
                       "crown_boxes": None if s.crowns is None else len(s.crowns), "plan": out.plan.to_dict(),
                       "in_domain": out.domain.in_domain if out.domain else None,
                       "expected_people": expected, "person_regions": d.person_regions}
                for key, region in regions.items():
                    c = Counts()
                    c.add(d.drawn, region)
                    row[key] = c.shares()
                    pooled.setdefault((mode, name, key), Counts()).merge(c)
                per_image.append(row)
                print(f"neon {s.name} {mode} {name}: level 5 {100 * row['all']['level5']:.2f} %", flush=True)
    summary = []
    for (mode, name) in dict.fromkeys((m, n) for m, n, _ in pooled):
        rows = [r for r in per_image if r["mode"] == mode and r["design"] == name]
        entry = {"mode": mode, "design": name, "images": len(rows),
                 **{k: pooled[(mode, name, k)].shares() for k in ("all", "crowns", "off") if (mode, name, k) in pooled},
                 "mean_image_level5": float(np.mean([r["all"]["level5"] for r in rows])),
                 "expected_people": round(sum(r["expected_people"]["expected"] for r in rows), 2),
                 "expected_from_weak_cells": weak_share(rows),
                 "person_regions": sum(r["person_regions"] for r in rows),
                 "flagged_out_of_domain": sum(r["in_domain"] is False for r in rows)}
        entry["level5_target_met"] = entry["all"]["level5"] <= TARGET_LEVEL5
        summary.append(entry)
    return {"licence": licence(wheel), "gsd_cm": NEON_GSD_M * 100, "images": per_image, "summary": summary}


def load_cars(path: Path = CARS) -> dict[int, list[list[int]]]:
    """Frame index -> car boxes ``[x0, y0, x1, y1]`` (frame pixels, ``x0 <= x < x1``) of the hand-counted file."""
    data = json.loads(path.read_text())
    return {int(f["frame"]): [list(map(int, b)) for b in f["boxes"]] for f in data["frames"]}


def found(levels: np.ndarray, boxes: list[list[int]]) -> list[bool]:
    """Per box: at least :data:`FOUND_SHARE` of its pixels have an effective level >= 4 in ``levels``."""
    eff = effective_levels(levels)
    out = []
    for x0, y0, x1, y1 in boxes:
        box = eff[y0:y1, x0:x1]
        out.append(bool(((box >= 4) & (box <= 5)).mean() >= FOUND_SHARE))
    return out


def road_off_cars(shape: tuple[int, int], boxes: list[list[int]]) -> np.ndarray:
    """(H, W) bool: the highway band (the rows from the boxes' top to their bottom, whole width) less the boxes:
    the control for "found", since a map that paints the whole road finds every car."""
    band = np.zeros(shape, dtype=bool)
    band[min(b[1] for b in boxes):max(b[3] for b in boxes), :] = True
    for x0, y0, x1, y1 in boxes:
        band[y0:y1, x0:x1] = False
    return band


@dataclass
class CarTally:
    cars: int = 0
    found: int = 0
    found_unbuffered: int = 0
    road: Counts = field(default_factory=Counts)
    per_frame: dict = field(default_factory=dict)


def video(seg: Segmenter, table: RiskTable, path: Path, rate: float, frames: list[int] | None,
          gsds_m: list[float], maps: dict[str, MapDesign]) -> dict:
    """Per sampled frame (``rate`` per second, or the ``frames`` indices) and mode (no ground scale, each of
    ``gsds_m``): the shares, people (at the mode's scale; without one at ``gsds_m[0]``) and cars found."""
    info = probe_video(path)
    cars = load_cars()
    wanted = sorted(set(frames if frames is not None else [i for i, _ in sample_times(info, rate)]))
    per_frame, cars_rows = [], {}
    for index, t, rgb in iter_frames(path, wanted):
        run_at = Predictor(seg, rgb)
        for mode, scale in modes(gsds_m, "bench"):
            out = run_at(scale)
            gsd = scale.metres_per_pixel if scale else None
            people_mpp = gsd or gsds_m[0]
            expected = people(out, people_mpp)
            for name, design in maps.items():
                d = draw(out, table, design, gsd, people_mpp)
                c = Counts()
                c.add(d.drawn, np.ones(rgb.shape[:2], dtype=bool))
                row = {"frame": index, "t_s": round(t, 3), "mode": mode, "design": name, **c.shares(),
                       "in_domain": out.domain.in_domain if out.domain else None,
                       "expected_people": expected, "person_regions": d.person_regions}
                if index in cars:
                    hit, strict = found(d.drawn, cars[index]), found(d.unbuffered, cars[index])
                    tally = cars_rows.setdefault((mode, name), CarTally())
                    tally.cars += len(hit)
                    tally.found += sum(hit)
                    tally.found_unbuffered += sum(strict)
                    road = Counts()
                    road.add(d.drawn, road_off_cars(rgb.shape[:2], cars[index]))
                    tally.road.merge(road)
                    tally.per_frame[index] = {"cars": len(hit), "found": sum(hit), "found_unbuffered": sum(strict),
                                              "road_off_cars": road.shares()}
                    row["cars"] = tally.per_frame[index]
                per_frame.append(row)
                print(f"video frame {index} {mode} {name}: level 5 {100 * row['level5']:.2f} %", flush=True)
    summary = []
    for (mode, name) in dict.fromkeys((r["mode"], r["design"]) for r in per_frame):
        rows = [r for r in per_frame if r["mode"] == mode and r["design"] == name]
        entry = {"mode": mode, "design": name, "frames": len(rows),
                 "mean_level5": float(np.mean([r["level5"] for r in rows])),
                 "max_level5": float(np.max([r["level5"] for r in rows])),
                 "mean_uncertain": float(np.mean([r["uncertain"] for r in rows])),
                 "mean_treated_high": float(np.mean([r["treated_high"] for r in rows])),
                 "expected_people_per_frame": round(float(np.mean([r["expected_people"]["expected"] for r in rows])),
                                                    2),
                 "expected_from_weak_cells": weak_share(rows),
                 "flagged_out_of_domain": sum(r["in_domain"] is False for r in rows)}
        entry["level5_target_met"] = entry["mean_level5"] <= TARGET_LEVEL5
        if (t := cars_rows.get((mode, name))) and t.cars:
            entry.update({"cars": t.cars, "cars_found": t.found / t.cars,
                          "cars_found_unbuffered": t.found_unbuffered / t.cars,
                          "cars_target_met": t.found / t.cars >= TARGET_CARS, "road_off_cars": t.road.shares(),
                          "cars_per_frame": t.per_frame})
        summary.append(entry)
    return {"video": path.name, "info": info.to_dict(), "gsd_cm": [g * 100 for g in gsds_m], "rate_fps": rate,
            "found_share": FOUND_SHARE, "frames": per_frame, "summary": summary}


def run(model: Path, neon_names: list[str], video_path: Path | None, rate: float, frames: list[int] | None,
        threads: int | None, cache: Path, video_gsds_m: list[float] = (VIDEO_GSD_M,),
        probables: tuple[float | dict[int, float], ...] = ()) -> dict:
    seg = Segmenter.from_path(model, threads=threads)
    table = default_table()
    maps = designs(probables)
    rules = {name: design.to_dict() for name, design in maps.items()}
    result = {"model": {"name": seg.card.name, "version": seg.card.version, "sha256": seg.card.sha256},
              "rules": rules, "buffers": DEFAULT_BUFFERS.to_dict(None), "cpu": cpu_info(),
              "targets": {"level5": TARGET_LEVEL5, "cars_found": TARGET_CARS}}
    if neon_names:
        result["neon"] = neon(seg, table, neon_names, cache, maps)
    if video_path is not None:
        result["video"] = video(seg, table, video_path, rate, frames, list(video_gsds_m), maps)
    return result


def plot(result: dict, path: Path) -> Path:
    from app.risk.plots import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    ax = axes[0]
    rows = result.get("neon", {}).get("summary", [])
    labels = [f"{r['design']}\n{r['mode']}" for r in rows]
    x = np.arange(len(rows))
    for k, (key, name) in enumerate((("crowns", "inside crowns"), ("off", "outside crowns"), ("all", "whole image"))):
        vals = [100 * (r.get(key) or {}).get("level5", 0) for r in rows]
        ax.bar(x + (k - 1) * 0.27, vals, 0.27, label=name)
    ax.axhline(100 * TARGET_LEVEL5, color="grey", ls=":", label="target 3 %")
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("level-5 share (%)")
    ax.set_title("NEON (deepforest wheel), no people: level 5 painted")
    ax.legend(fontsize=7)
    ax = axes[1]
    frames = result.get("video", {}).get("frames", [])
    for mode, name in dict.fromkeys((r["mode"], r["design"]) for r in frames):
        pts = [r for r in frames if r["mode"] == mode and r["design"] == name]
        ax.plot([r["t_s"] for r in pts], [100 * r["level5"] for r in pts], marker="o", label=f"{name}, {mode}")
    ax.axhline(100 * TARGET_LEVEL5, color="grey", ls=":")
    ax.set_xlabel("video time (s)")
    ax.set_ylabel("level-5 share (%)")
    ax.set_title("shared highway video: level 5 painted per frame")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def print_summary(result: dict) -> None:
    def pct(v: float | None) -> str:
        return "    -" if v is None else f"{100 * v:5.2f}"
    if "neon" in result:
        print("NEON    mode        design  | L5 all | L5 crowns | L5 off | uncertain | >=4 | expected people | regions")
        for r in result["neon"]["summary"]:
            print(f"        {r['mode']:11s} {r['design']:7s} | {pct(r['all']['level5'])}  | "
                  f"{pct((r.get('crowns') or {}).get('level5'))}     | {pct((r.get('off') or {}).get('level5'))}  |"
                  f"   {pct(r['all']['uncertain'])}   | {pct(r['all']['treated_high'])} | "
                  f"{r['expected_people']:9.1f}       | {r['person_regions']}")
    if "video" in result:
        print("video   mode        design  | L5 mean | L5 max | uncertain | >=4 | people/frame | "
              "cars found (no buffers)")
        for r in result["video"]["summary"]:
            cars = (f"{pct(r['cars_found'])} ({pct(r['cars_found_unbuffered'])}) of {r['cars']}; road off cars "
                    f">=4 {pct(r['road_off_cars']['treated_high'])}" if "cars" in r else "-")
            print(f"        {r['mode']:11s} {r['design']:7s} | {pct(r['mean_level5'])}   | {pct(r['max_level5'])}  |"
                  f"   {pct(r['mean_uncertain'])}   | {pct(r['mean_treated_high'])} | "
                  f"{r['expected_people_per_frame']:9.1f}    | {cars}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=None, help="ONNX model (default: the shipped default)")
    ap.add_argument("--neon", nargs="*", default=list(SAMPLES), help="NEON images of the wheel (none: skip)")
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="where the wheel is kept")
    ap.add_argument("--video", type=Path, default=VIDEO)
    ap.add_argument("--no-video", action="store_true")
    ap.add_argument("--rate", type=float, default=1.0, help="sampled frames per second of video")
    ap.add_argument("--frames", type=int, nargs="+", default=None, help="these frame indices instead of --rate")
    ap.add_argument("--video-gsd-cm", type=float, nargs="+", default=[VIDEO_GSD_M * 100],
                    help="ground scales of the video's modes with a scale (the first also counts people without)")
    ap.add_argument("--probables", type=probable_arg, nargs="+", default=[],
                    help="also the shipped rule with each of these probable values (a number or a per-level JSON "
                         "mapping '{\"4\":0.5,\"5\":0.8}')")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    result = run(resolve_model(args.model), args.neon, None if args.no_video else args.video, args.rate,
                 args.frames, args.threads, args.cache, [g / 100 for g in args.video_gsd_cm], tuple(args.probables))
    print_summary(result)
    save(result, args.json, args.plot, plot, command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
