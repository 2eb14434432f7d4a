"""The SORA 2.5-structured mitigation evidence of a report (``report["sora"]``), built from what
:func:`app.services.reports.gather` already collected: M1(A) sheltering (structure vs open ground and the
open-air assembly check), M1(B)/M1(C) people and vehicles observed per image and over each video's sampled
frames, emergency landing (ranked zones and the decision rule) and, for a flight with an operational volume,
what the imagery saw of it (``volume``: coverage, people and zones inside, what was not seen). Each section is
``integrity`` (the figures) and ``assurance`` (method, data, validation, reviewer sign-off). Supporting evidence
only, never a GRC or SAIL determination. Reads no database and no files: plain functions over the gathered rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app import models
from app.risk import observation, sheltering

SORA_NOTE = (
    "Supporting evidence for the operator's SORA 2.5 ground-risk mitigations M1(A) sheltering, M1(B) operational "
    "restrictions and M1(C) ground observation, and for emergency-landing planning, measured on these images "
    "only. Each section gives its integrity figures and their assurance (method, data, validation, reviewer "
    "sign-off). It is not a GRC or SAIL determination and claims no mitigation or robustness level: the operator "
    "makes those in its SORA assessment.")
M1A_METHOD = ("share of the labelled pixels of the map of record (an accepted correction filled in by the "
              "model's prediction, else the prediction) that are structure (SDD class roof) and open ground "
              "(every other labelled class); people from the same map (connected person regions); the risk "
              "table and decision rule do not enter")
OUTSIDE = "outside the model's validated domain: not assessable here"
M1BC_METHOD = ("people, cars and bicycles counted as connected regions of their SDD class on the map of record "
               "(at least {people} m², {cars} m² and {bicycles} m² of ground with a ground scale, else "
               "{px} px); video frames on the model's class map of each sampled frame, at its time in the video")
LANDING_METHOD = ("landing-zone search on the risk map (class map of record, risk table, decision rule, safety "
                  "buffers), ranked by score")

VOLUME_METHOD = ("the analysed images' footprints (GPS, height above ground, camera and yaw, or a GeoTIFF's "
                 "geotransform) laid on the uploaded operational volume, areas in metres in the UTM zone of its "
                 "centre; people on the cells of each image inside the volume; landing zones whose centre lies in it")


@dataclass(frozen=True)
class MapEvidence:
    """One analysed image's class map of record, reduced to what the SORA sections show."""

    media: models.Media
    shelter: sheltering.Shelter
    observed: dict
    metres_per_pixel: float | None  # of the map's pixels
    width: int
    height: int


@dataclass(frozen=True)
class Method:
    """What every SORA section's assurance names as its method and validation."""

    app_version: str
    models_used: list[dict]
    table: dict
    rule: dict
    buffers: str
    card: dict | None
    zone_settings: dict


def _validation(card: dict | None, focus: tuple[str, ...]) -> dict | None:
    """The model's validation figures a section relies on: overall metrics, and IoU (and recall where the card
    has it) of the ``focus`` classes on val."""
    if card is None:
        return None
    mt = card.get("metrics") or {}
    limits = {row["name"]: row for row in mt.get("validated_limits") or []}
    ious = {row["name"]: row["iou"] for row in (mt.get("classes") or {}).get("per_class_iou") or []}
    return {"model": f"{card['name']} {card['version']}", "matches_predictions": card["matches_predictions"],
            "class_miou": (mt.get("classes") or {}).get("miou"), "risk_miou": (mt.get("risk") or {}).get("miou"),
            "images": mt.get("images"), "high_risk_called_safe": mt.get("high_risk_called_safe"),
            "classes": [{"name": n, "iou": ious.get(n), "recall": (limits.get(n) or {}).get("recall")}
                        for n in focus]}


def _assurance(method: Method, summary: str, media: list[models.Media], reviews: list[dict],
               frame_of: dict[int, int], focus: tuple[str, ...]) -> dict:
    """Method, data, validation and reviewer sign-off of one SORA section over ``media``."""
    ids = {m.id for m in media}
    accepted = [r for r in reviews if r["status"] == "accepted"
                and (r["media_id"] in ids or frame_of.get(r["media_id"]) in ids)]
    signed = {r["media_id"] for r in accepted} | {frame_of.get(r["media_id"]) for r in accepted}
    return {
        "method": {"summary": summary, "app": f"groundrisk {method.app_version}",
                   "models": [{k: u[k] for k in ("name", "version", "sha256", "retrain") if k in u}
                              for u in method.models_used],
                   "risk_table": {k: method.table[k] for k in ("id", "name", "version", "levels_sha256")},
                   "decision_rule": {k: method.rule.get(k) for k in ("name", "label", "sha256")},
                   "safety_buffers": method.buffers},
        "data": [{"media_id": m.id, "filename": m.filename, "kind": m.kind, "sha256": m.sha256,
                  "taken_at": m.taken_at} for m in media],
        "validation": _validation(method.card, focus),
        "sign_off": {"accepted": [{k: r.get(k) for k in ("media_id", "filename", "label_version", "author",
                                                         "reviewer", "reviewed_at", "comment")} for r in accepted],
                     "unreviewed": [m.filename for m in media if m.id not in signed]}}


def _sheltering(method: Method, items: list[dict], evidence: list[MapEvidence], reviews: list[dict],
                frame_of: dict[int, int], media_rows: dict[int, models.Media], people_density: dict) -> dict:
    """M1(A): structure and open-ground shares per map and for the flight, and the open-air assembly check."""
    by_id, recall = {i["id"]: i for i in items}, people_density.get("person_recall")
    rows = []
    for e in evidence:
        people = by_id[e.media.id].get("people") or {}
        expected = people.get("people")  # the expected count (or a certified label's regions); None: excluded
        rows.append({"media_id": e.media.id, "filename": e.media.filename, "kind": "image",
                     "structure_share": e.shelter.structure_share, "open_share": e.shelter.open_share,
                     "ground_m2": e.width * e.height * e.metres_per_pixel ** 2 if e.metres_per_pixel else None,
                     "people": expected, "people_low": people.get("low"), "people_high": people.get("high"),
                     "people_basis": people.get("basis"), "density_per_km2": people.get("density_per_km2"),
                     "assembly": sheltering.assembly(expected, people.get("density_per_km2"), recall)
                     if expected is not None else sheltering.not_assessable(people.get("excluded"))})
    videos = [i for i in items if (i.get("video") or {}).get("frames")]
    for i in videos:
        frames = i["video"]["frames"]
        share = [f["structure_share"] for f in frames if f["structure_share"] is not None]
        outside = ((i.get("prediction") or {}).get("domain") or {}).get("in_domain") is False
        top = max(frames, key=lambda f: f["people"] or 0)  # the frame with the most people
        dens = top["people"] / (top["area_m2"] / 1e6) if top["area_m2"] and top["people"] is not None else None
        rows.append({"media_id": i["id"], "filename": i["filename"], "kind": "video", "frames": len(frames),
                     "structure_share": float(np.mean(share)) if share else None,
                     "open_share": 1.0 - float(np.mean(share)) if share else None,
                     "ground_m2": top["area_m2"], "people": None if outside else top["people"],
                     "density_per_km2": None if outside else dens,
                     "assembly": sheltering.not_assessable(OUTSIDE) if outside
                     else sheltering.assembly(top["people"], dens, recall)})
    media = [media_rows[r["media_id"]] for r in rows]
    return {"integrity": {"structure_classes": list(sheltering.STRUCTURE_CLASSES), "maps": rows,
                          "flight": sheltering.pool([e.shelter for e in evidence],
                                                    [e.metres_per_pixel for e in evidence]),
                          "flight_density_per_km2": people_density.get("density_per_km2"),
                          "flight_band": people_density.get("band"), "assembly_rule": sheltering.ASSEMBLY_RULE,
                          "assembly_flagged": [r["filename"] for r in rows if r["assembly"]["flagged"]]},
            "assurance": _assurance(method, M1A_METHOD, media, reviews, frame_of, ("roof", "person"))}


def _observation(method: Method, items: list[dict], evidence: list[MapEvidence], reviews: list[dict],
                 frame_of: dict[int, int], media_rows: dict[int, models.Media]) -> dict:
    """M1(B)/M1(C): people and vehicles per image (when it was taken, the ground it covers) and over each
    video's sampled frames (the times they were seen)."""
    keys = tuple(observation.OBSERVED)
    images = []
    for e in evidence:
        mpp = e.metres_per_pixel
        images.append({"media_id": e.media.id, "filename": e.media.filename, "taken_at": e.media.taken_at,
                       "footprint_m": [e.width * mpp, e.height * mpp] if mpp else None,
                       "area_m2": e.width * e.height * mpp ** 2 if mpp else None,
                       **{k: e.observed[k] for k in keys}, **{f"{k}_share": e.observed[f"{k}_share"] for k in keys},
                       "min_region_px": e.observed["min_region_px"]})
    videos = []
    for i in items:
        v = i.get("video") or {}
        if not v.get("frames"):
            continue
        frames, summ = v["frames"], v["summary"]
        seen = [{"t_s": f["t_s"], "index": f["index"], **{k: f[k] for k in keys}} for f in frames
                if any(f[k] for k in keys)]
        videos.append({"media_id": i["id"], "filename": i["filename"], "taken_at": i["taken_at"],
                       "frames": len(frames), "t_first": summ["t_first"], "t_last": summ["t_last"],
                       "people_frames": summ["people_frames"], "people_max": summ["people_max"],
                       "t_first_people": summ["t_first_people"], "t_last_people": summ["t_last_people"],
                       **{f"{k}_max": max((f[k] or 0 for f in frames), default=0) for k in keys},
                       "vehicle_frames": sum(1 for f in frames if f["cars"] or f["bicycles"]), "sightings": seen})
    areas = [r["area_m2"] for r in images]
    totals = {**{k: sum(r[k] for r in images) for k in keys},
              "area_m2": sum(areas) if areas and all(a is not None for a in areas) else None}
    min_m2 = {k: f"{v:g}" for k, v in observation.MIN_REGION_M2.items()}
    media = [media_rows[r["media_id"]] for r in (*images, *videos)]
    return {"integrity": {"classes": dict(observation.OBSERVED), "images": images, "videos": videos,
                          "totals": totals},
            "assurance": _assurance(method, M1BC_METHOD.format(**min_m2, px=observation.MIN_REGION_PX), media,
                                    reviews, frame_of, tuple(observation.OBSERVED.values()))}


def _landing(method: Method, items: list[dict], reviews: list[dict], frame_of: dict[int, int],
             media_rows: dict[int, models.Media]) -> dict:
    """Emergency landing: each image's ranked zones (radius and clearances in metres when the scale is known)
    and the decision rule they were found under; the image sections hold the overlays and every reason."""
    k, rows = method.zone_settings["max_level"], []
    for i in items:
        info = i.get("landing_zone_search")
        if info is None:
            continue
        zones_out = []
        for rank, z in enumerate(i["landing_zones"], 1):
            hazard = next((r for r in z.get("reasons") or [] if r.get("kind") == "hazard"), None)
            zones_out.append({"rank": rank, "x": z["x"], "y": z["y"], "radius_px": z["radius_px"],
                              "radius_m": z.get("radius_m"), "score": z["score"],
                              "hazard": None if hazard is None else {key: hazard.get(key) for key in (
                                  "name", "level", "distance_px", "distance_m")}})
        rows.append({"media_id": i["id"], "filename": i["filename"], "scale_label": i["scale_label"],
                     "error": info.get("error"), "radius_px": info.get("radius_px"), "radius_m": info.get("radius_m"),
                     "buffers_px": info.get("buffers_px"), "buffers_m": info.get("buffers_m"), "zones": zones_out})
    rule = (f"a zone is a disc of the given radius holding no pixel of level ≥ {k} (unknown pixels count as "
            f"level ≥ {k}) on the risk map under the decision rule '{method.rule.get('label')}' grown by the "
            f"'{method.buffers}' safety buffers, kept clear of higher levels by a buffer per level and inside the "
            "image; ranked by score (0 best: mean risk, distance to hazards, uncertain pixels, distance from the "
            "image centre)")
    media = [media_rows[r["media_id"]] for r in rows]
    return {"integrity": {"max_level": k, "decision_rule": rule, "images": rows},
            "assurance": _assurance(method, LANDING_METHOD, media, reviews, frame_of, ("person", "car"))}


def _volume(method: Method, volume: dict | None, reviews: list[dict], frame_of: dict[int, int],
            media_rows: dict[int, models.Media]) -> dict | None:
    """The operational volume (:mod:`app.services.volume_evidence`): its coverage, people and landing zones
    inside it and what was not seen as ``integrity``; the assurance over the analysed images that overlap it."""
    if volume is None:
        return None
    media = [media_rows[i] for i in volume["media_ids"]]
    return {"integrity": volume,
            "assurance": _assurance(method, VOLUME_METHOD, media, reviews, frame_of, ("person",))}


def sora_sections(method: Method, items: list[dict], evidence: list[MapEvidence], reviews: list[dict],
                  frame_of: dict[int, int], media_rows: dict[int, models.Media], people_density: dict,
                  volume: dict | None = None) -> dict:
    """``report["sora"]``: the SORA 2.5-structured mitigation evidence (M1(A), M1(B)/M1(C), emergency landing,
    and with an operational ``volume`` what the imagery saw of it), each as ``integrity`` (the figures) and
    ``assurance`` (method, data, validation, reviewer sign-off)."""
    return {"note": SORA_NOTE,
            "m1a": _sheltering(method, items, evidence, reviews, frame_of, media_rows, people_density),
            "m1bc": _observation(method, items, evidence, reviews, frame_of, media_rows),
            "landing": _landing(method, items, reviews, frame_of, media_rows),
            "volume": _volume(method, volume, reviews, frame_of, media_rows)}
