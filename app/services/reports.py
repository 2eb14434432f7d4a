"""Evidence reports: everything a regulator needs about one flight (or selected media), as one plain dict.

:func:`gather` reads the database and stored files and returns JSON-ready data; the HTML/PDF rendering
(:mod:`app.reporting`) and the JSON download show exactly this dict, so the three never disagree. No HTTP
here: the CLI (``groundrisk report``) and the API both call :func:`gather`.

Beside the inputs, model, risk table and per-image maps, the dict holds ``sora``
(:func:`app.services.sora_evidence.sora_sections`: M1(A) sheltering, M1(B)/M1(C) people and vehicles observed,
emergency landing, each with its integrity figures and assurance) and, per video, ``video``
(:func:`video_section`): its sampled frames' max risk level, level shares and people over time with a timeline
plot; per orthomosaic, ``orthomosaic`` (:func:`ortho_section`): its georeference and its latest finished run's
figures as the ``ortho`` job stored them, a risk overview and the sha256 of the run's COGs. Supporting evidence
only, never a GRC or SAIL determination.

Review states and corrections come from the annotation/review tables when this installation has them
(:func:`reviews_for`, :func:`corrections_for` are the only places that know about them); the audit trail
from ``AuditEvent`` when present.
"""

from __future__ import annotations

import base64
import hashlib
import zipfile
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from sqlalchemy import exists, select
from sqlalchemy.orm import Session

import app
from app import models
from app.db import get_row
from app.geo.footprint import pixel_to_wgs84
from app.geo.objects import NOT_ASSESSABLE
from app.maps import ground, layers, zones
from app.ml.cpu import cpu_info
from app.ml.model_card import ModelCard, sha256_file
from app.risk import density, observation, sheltering
from app.risk.buffers import DEFAULT as DEFAULT_BUFFERS
from app.risk.buffers import SafetyBuffers
from app.risk.decision import DecisionRule, default_rule, rule_by_name
from app.risk.maps import fill_unlabelled
from app.risk.tables import RiskTable
from app.risk.taxonomy import CLASS_NAMES, CLASSES, IGNORE_INDEX, LEVELS, NUM_LEVELS, PERSON_CLASS_ID
from app.services import audit, orthomosaics, risk_tables, sora_evidence
from app.services import audit as audit_service
from app.services import flights as flight_service
from app.services import labels as label_service
from app.services.errors import Invalid
from app.services.media import risk_summary, uploads
from app.services.report_images import key_frames, ortho_overview_uri, overlay_uri
from app.services.report_progress import Step
from app.services.retraining import verdict
from app.services.signing import digest
from app.services.video import runs as video_runs
from app.services.volume_evidence import VolumeEvidence
from app.storage import Storage
from app.vocabulary import JobStatus, MediaKind

REPORT_FORMAT = 1
SCOPE = (
    "This report is image-based, SORA-informed evidence for ground-risk mitigation and emergency-landing "
    "planning: per-pixel class and risk maps of nadir aerial images, derived by a segmentation model and a "
    "class-to-risk table, and candidate landing zones on those maps. It is not a GRC or SAIL determination "
    "(ground risk class, specific assurance and integrity level) and does not replace the operator's SORA "
    "assessment; map quality is bounded by the "
    "model's measured metrics below, and metric distances by the ground scale shown with them."
)


def _iso(dt: datetime | None) -> str | None:
    return None if dt is None else dt.replace(microsecond=0).isoformat()


def installed_card(settings) -> ModelCard | None:
    """The card of the model ``settings`` resolve to (sha256 verified), or None when none is installed."""
    from app.ml.model_card import ModelCardError, load_card
    from app.ml.shipped import ModelNotInstalled, resolve_model

    try:
        return load_card(resolve_model(settings.model), verify=True)
    except (ModelNotInstalled, ModelCardError, OSError):
        return None


def _metrics(metrics: dict | None) -> dict | None:
    """The measured metrics of a card (evaluate-style JSON), reduced to what the report shows."""
    if not isinstance(metrics, dict) or not metrics:
        return None
    out: dict = {}
    cls = metrics.get("classes") or {}
    if cls:
        names = cls.get("names") or list(CLASS_NAMES)
        ious = cls.get("per_class_iou") or []
        out["classes"] = {k: cls.get(k) for k in ("acc", "miou", "f1", "bal_acc")}
        out["classes"]["per_class_iou"] = [{"class_id": i, "name": names[i] if i < len(names) else str(i),
                                            "iou": v} for i, v in enumerate(ious)]
        out["validated_limits"] = _limits(cls.get("confusion"), ious)
    risk = metrics.get("risk") or {}
    if risk:
        ious = risk.get("per_class_iou") or []
        out["risk"] = {k: risk.get(k) for k in ("acc", "miou", "f1", "bal_acc")}
        out["risk"]["per_level_iou"] = [{"level": i, "name": LEVELS[i].name if i < NUM_LEVELS else str(i),
                                         "iou": v} for i, v in enumerate(ious)]
        out["risk"]["confusion"] = risk.get("confusion")
    for k in ("person_iou", "high_risk_called_safe", "people_called_safe", "images"):
        if k in metrics:
            out[k] = metrics[k]
    if "landing_zones" in metrics:
        lz = metrics["landing_zones"]
        out["landing_zones"] = {k: lz.get(k) for k in ("k", "images", "top1", "top5", "offending_classes")}
    return out


LIMIT_CLASSES = ("person", "dog", "car", "bicycle")
"""The classes whose validated recall and IoU a regulator needs to see: what the model misses is called safe."""


def _limits(confusion: list | None, ious: list) -> list[dict] | None:
    """Recall (true pixels found) and IoU on the validation set for :data:`LIMIT_CLASSES`."""
    if not confusion:
        return None
    cm = np.asarray(confusion)
    rows = []
    for name in LIMIT_CLASSES:
        c = CLASS_NAMES.index(name)
        truth = int(cm[c].sum())
        rows.append({"name": name, "recall": float(cm[c, c] / truth) if truth else None,
                     "iou": ious[c] if c < len(ious) else None, "pixels": truth})
    return rows


def _record_ids(storage: Storage, pred: models.Prediction, record: models.Label | None
                ) -> tuple[np.ndarray, np.ndarray | None]:
    """The class map of record (an accepted label filled in by the prediction, else the prediction) and the
    pixels that label changed (labelled and unlike the prediction; None without a label)."""
    ids = label_service.read_mask(storage, pred.mask_sha256)
    if record is None:
        return ids, None
    label = label_service.read_mask(storage, record.mask_sha256)
    return fill_unlabelled(label, ids), (label != IGNORE_INDEX) & (label != ids)


def _people(storage: Storage, pred: models.Prediction, record: models.Label | None, ids: np.ndarray | None,
            fixed: np.ndarray | None, problem: str | None, scale) -> dict:
    """The people on one image: the **expected count** from the calibrated P(person) of the stored probabilities
    at the image's ground scale (app.risk.density.expected_people, with its interval), or the person regions of
    a certified label (every pixel checked: the truth of record); left out, saying why, without a ground scale,
    outside the model's validated domain ("not assessable here") or when the map cannot be read."""
    if scale is None:
        return {"people": None, "excluded": "no ground scale (flight altitude and camera, or EXIF): no area"}
    if record is not None and record.certified:
        if ids is None:
            return {"people": None, "excluded": problem}
        count = density.count_people(ids, scale.metres_per_pixel)
        return {"people": count.people, "basis": "person regions of the certified label",
                "area_km2": count.area_km2, "density_per_km2": count.density_per_km2,
                "band": density.band(count.density_per_km2), "min_region_px": count.min_region_px, "_count": count}
    if (pred.domain or {}).get("in_domain") is False:
        return {"people": None, "excluded": "outside the model's validated domain: not assessable here"}
    if not pred.probs_sha256:
        return {"people": None, "excluded": "no stored probabilities (a prediction made before they were kept)"}
    try:
        probs = layers.decode_probs(storage.read("probs", pred.probs_sha256))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        return {"people": None, "excluded": f"probabilities unreadable: {exc}"}
    media, person, basis = pred.media, probs[PERSON_CLASS_ID], "expected count from the calibrated P(person)"
    if record is not None:  # the pixels the reviewed label changed are known; the model's elsewhere
        if ids is None:
            return {"people": None, "excluded": problem}
        person = density.record_person_prob(person, fixed, ids == PERSON_CLASS_ID)
        basis += " outside the accepted label's changed pixels, which count as they are labelled"
    got = density.expected_people(person, (media.height, media.width), scale.metres_per_pixel)
    return {"people": round(got.expected, 2), "basis": basis, **got.to_dict(),
            "band": density.band(got.density_per_km2), "_count": got, "_person": person}


def _person_recall(card_part: dict | None) -> float | None:
    """The model's person recall on val (its card's validated limits), or None."""
    limits = ((card_part or {}).get("metrics") or {}).get("validated_limits") or []
    return next((row["recall"] for row in limits if row["name"] == "person"), None)


def model_section(card: ModelCard | None, used: list[dict]) -> dict | None:
    """Model card (version, sha256, training data and licence, metrics); ``matches`` tells whether the
    predictions in the report were made by this very file."""
    if card is None:
        return None
    extra = card.extra
    return {"name": card.name, "version": card.version, "sha256": card.sha256, "architecture": card.architecture,
            "training": extra.get("training"), "training_summary": training_summary(extra.get("training")),
            "licence": extra.get("licence") or extra.get("license"),
            "created": extra.get("created"), "metrics": _metrics(extra.get("metrics")), "gsd": extra.get("gsd"),
            "decision": (extra.get("metrics") or {}).get("decision"), "calibration": _calibration(extra),
            "domain": extra.get("domain"), "by_cpu": cpu_section(extra),
            "matches_predictions": bool(used) and all(m["sha256"] == card.sha256 for m in used)}


TRAINING_CONFIG_KEYS = ("arch", "input_w", "input_h", "crop", "batch", "lr", "weight_decay", "bf16")
"""The training configuration entries the report's model card shows (the JSON keeps all of ``training``)."""


def training_summary(training: object) -> list[dict]:
    """A card's ``training`` record as a few ``{"label", "value"}`` rows for the report: data, split, schedule,
    the last epoch's metrics (not the whole history), the main configuration, initialisation and export parity;
    other entries as they are when they are short. Values are scalars or flat dicts (the template formats them)."""
    if not training:
        return []
    if not isinstance(training, dict):
        return [{"label": "Training", "value": str(training)}]
    t, rows = dict(training), []

    def take(label: str, value: object) -> None:
        if value not in (None, "", [], {}):
            rows.append({"label": label, "value": value})

    take("Data", t.pop("data", None))
    split = t.pop("split", None)
    take("Split", split if not isinstance(split, dict) else {k: v for k, v in split.items()})
    take("Schedule", {k: t.pop(k) for k in ("epochs", "iterations", "minutes") if k in t})
    history = t.pop("history", None)
    if isinstance(history, list) and history and isinstance(history[-1], dict):
        last = {k: v for k, v in history[-1].items() if not isinstance(v, (dict, list))}
        take(f"Last of {len(history)} evaluations", last)
    config = t.pop("config", None)
    if isinstance(config, dict):
        take("Configuration", {k: config[k] for k in TRAINING_CONFIG_KEYS if k in config})
    take("Initialised from", t.pop("init_from", None))
    parity = t.pop("parity_torch_vs_onnxruntime", None)
    take("Export parity (PyTorch vs ONNX Runtime)", parity if isinstance(parity, dict) else None)
    scalar = (str, int, float, bool, type(None))
    for key, value in t.items():
        short = isinstance(value, scalar) and len(str(value)) <= 200
        if short or (isinstance(value, dict) and all(isinstance(v, scalar) for v in value.values())):
            take(key.replace("_", " ").capitalize(), value)
    return rows


def cpu_section(extra: dict, here: str | None = None) -> dict | None:
    """The card's figures per CPU kind (``metrics_by_cpu``, one entry per int8 kernel path it was measured on)
    and whether they include the int8 path ``here`` of the server that makes the report (default:
    :func:`app.ml.cpu.cpu_info`'s; where a Celery worker on another machine ran the predictions, that
    machine's path is not known here); None for a card without them."""
    by_cpu = extra.get("metrics_by_cpu") or {}
    if not by_cpu:
        return None
    here = here or cpu_info()["int8_path"]
    keys = ("class_miou", "risk_miou", "person_iou", "high_risk_called_safe")
    return {"here": here, "here_measured": here in by_cpu,
            "measured": [{"int8_path": path, "cpu": (e.get("cpu") or {}).get("model"), "images": e.get("images"),
                          **{k: e.get(k) for k in keys}} for path, e in sorted(by_cpu.items())]}


def _calibration(extra: dict) -> dict | None:
    cal = extra.get("calibration")
    return None if not cal else {k: cal.get(k) for k in ("temperature", "ece_before", "ece_after", "split")}


def table_section(session: Session, table: RiskTable) -> dict:
    """The report's part on the stored version ``table``: its levels (and their digest), who saved it and when."""
    author, created_at, is_default = risk_tables.saved(session, table)
    return {"id": table.id, "name": table.name, "version": table.version, "note": table.note, "author": author,
            "created_at": _iso(created_at), "is_default": is_default,
            "entries": [{"class_id": c.id, "name": c.name, "level": lv, "level_name": LEVELS[lv].name}
                        for c, lv in zip(CLASSES, table.levels)], "levels_sha256": digest(list(table.levels))}


def _labels(session: Session, media_ids: list[int]) -> list:
    """Label versions (issue 6's ``label`` table: corrected masks carrying their review state) of the media;
    [] when this installation has no such table."""
    cls = getattr(models, "Label", None)
    if cls is None or not media_ids:
        return []
    return list(session.scalars(select(cls).where(cls.media_id.in_(media_ids)).order_by(cls.media_id, cls.id)))


def reviews_for(session: Session, media_ids: list[int]) -> list[dict]:
    """Review states of the media's labels (submitted / approved / rejected, reviewer, comment); the only
    function besides :func:`corrections_for` that knows the review schema. [] without it."""
    out = []
    for lab in _labels(session, media_ids):
        if getattr(lab, "status", "draft") == "draft":
            continue
        out.append({"media_id": lab.media_id, "label_id": lab.id, "label_version": lab.version, "status": lab.status,
                    "author": lab.author, "submitted_at": _iso(getattr(lab, "submitted_at", None)),
                    "reviewer": getattr(lab, "reviewer", None), "reviewed_at": _iso(getattr(lab, "reviewed_at", None)),
                    "comment": getattr(lab, "review_comment", None)})
    return out


def corrections_for(session: Session, media_ids: list[int]) -> list[dict]:
    """Corrections made: every saved label version (who, when, share of pixels changed from the prediction)."""
    return [{"media_id": lab.media_id, "label_id": lab.id, "label_version": lab.version, "author": lab.author,
             "created_at": _iso(lab.created_at), "changed_share": getattr(lab, "changed_share", None),
             "labelled_share": getattr(lab, "labelled_share", None), "status": getattr(lab, "status", None),
             "corrects_prediction": getattr(lab, "prediction_id", None),
             "parent_label_id": getattr(lab, "parent_label_id", None), "mask_sha256": lab.mask_sha256}
            for lab in _labels(session, media_ids)]


def audit_for(session: Session, objects: set[tuple[str, str]], limit: int = 1000) -> list[dict]:
    """Audit events about ``objects`` ((object_type, id) pairs: the flight, its media, jobs, labels, the table)."""
    cls, out = models.AuditEvent, []
    for ev in session.scalars(select(cls).where(cls.object_id.in_({i for _, i in objects})).order_by(cls.id)):
        if (str(ev.object_type), str(ev.object_id)) in objects:
            out.append({"at": _iso(ev.at), "actor": ev.actor, "action": ev.action, "object_type": ev.object_type,
                        "object_id": ev.object_id, "before": ev.before, "after": ev.after})
            if len(out) >= limit:
                break
    return out


# --- SORA 2.5 mitigation evidence and videos ---------------------------------------------------------------

def _frame_observed(storage: Storage, frame: models.Frame, mpp: float | None) -> dict:
    """People/cars/bicycles on a frame's class map; the mask is read only where its class shares show any."""
    shares, pred = frame.class_shares or [], frame.frame_prediction
    zero = {k: 0 for k in observation.OBSERVED}
    if not any(shares[c] > 0 for c in observation.OBSERVED_IDS.values() if c < len(shares)):
        return zero
    try:
        seen = observation.observe(label_service.read_mask(storage, pred.mask_sha256), mpp)
    except (OSError, ValueError, cv2.error):
        return {k: None for k in observation.OBSERVED}
    return {k: seen[k] for k in observation.OBSERVED}


def video_section(session: Session, storage: Storage, media: models.Media, scale, rule: DecisionRule | None = None,
                  buffers: SafetyBuffers = DEFAULT_BUFFERS, with_images: bool = True) -> dict | None:
    """A video's latest analysis run for the report: per sampled frame its time, max risk level (raw and
    remembered) and level shares under the run's risk table, structure share and the people and vehicles
    counted on its class map; the summary over time, the timeline plot (a PNG data: URI) and ``key_frames``
    (app.services.report_images: each under its risk layer by the run's table, ``rule`` and ``buffers``, and its
    remembered risk; [] unless ``with_images``). None without run."""
    found = video_runs.latest_run(session, media)
    if found is None:
        return None
    pred, run = found
    rows, run_frames = [], video_runs.frames(session, pred.id)
    for fr in run_frames:
        mpp = scale.metres_per_pixel * media.width / fr.width if scale is not None and fr.width else None
        rows.append({"frame_id": fr.id, "position": fr.position, "index": fr.index, "t_s": fr.t_s,
                     "max_level": fr.raw_max, "remembered_max": fr.remembered_max,
                     "level_shares": [float(v) for v in fr.raw_shares],
                     "structure_share": sheltering.structure_share_of(fr.class_shares) if fr.class_shares else None,
                     "area_m2": fr.width * fr.height * mpp ** 2 if mpp else None,
                     **_frame_observed(storage, fr, mpp)})
    plot = None
    if rows:
        png = observation.timeline_png([r["t_s"] for r in rows], [r["max_level"] for r in rows],
                                       [r["level_shares"] for r in rows], [lv.color for lv in LEVELS],
                                       [r["people"] for r in rows], title=f"{media.filename}: sampled frames")
        plot = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    settings = (run.summary or {}).get("settings") or {}
    table, run_table = settings.get("risk_table"), risk_tables.find(session, run.risk_table_id)
    if table is None:
        table = {"name": run_table.name, "version": run_table.version} if run_table is not None else None
    keys = key_frames(storage, run_frames, rows, run_table, rule if rule is not None else default_rule(), buffers) \
        if with_images and run_table is not None else []
    info = media.video or {}
    return {"prediction_id": pred.id, "status": pred.status, "model_name": pred.model_name,
            "model_version": pred.model_version, "risk_table": table, "rate_fps": run.rate_fps,
            "start_s": run.start_s, "end_s": run.end_s,
            "memory": {"window": run.window, "decay": run.decay} if run.window else None,
            "total_frames": run.total_frames, "frames_done": len(rows), "duration_s": info.get("duration_s"),
            "fps": info.get("fps"), "frames": rows, "summary": observation.timeline_summary(rows), "plot": plot,
            "key_frames": keys}


# --- orthomosaics -------------------------------------------------------------------------------------------

ORTHO_TOP_OBJECTS = 10
"""The probable people and vehicles an orthomosaic's section lists (the largest first); all are counted."""
ORTHO_PEOPLE = "expected count of the orthomosaic's run: the calibrated P(person) of each window's core"


@lru_cache(maxsize=64)
def _file_sha256(path: Path, size: int, mtime_ns: int) -> str:
    """The sha256 of the file at ``path``, cached by its size and time (a run's COGs are written once)."""
    return sha256_file(path)


def _cog_provenance(storage: Storage, media: models.Media, pred_id: int) -> dict:
    """Per layer COG of run ``pred_id``: its file name in the store, size and sha256 (None: the file is missing)."""
    out = {}
    for layer in orthomosaics.LAYERS:
        path = orthomosaics.output_path(storage, media, pred_id, layer)
        try:
            st = path.stat()
        except OSError:
            out[layer] = {"file": path.name, "bytes": None, "sha256": None}
            continue
        out[layer] = {"file": path.name, "bytes": st.st_size, "sha256": _file_sha256(path, st.st_size, st.st_mtime_ns)}
    return out


def ortho_section(storage: Storage, media: models.Media, with_overview: bool = True) -> dict:
    """The report's part on orthomosaic ``media``: name, size, CRS, transform and GSD (from the geotransform) and,
    of its latest finished run (an ``ortho`` job's stored figures, counted on its risk COG at full resolution):
    model, risk table, decision rule and buffers, level shares, max level and uncertain share, its landing zones
    (the best it kept, with their coordinates), probable people and vehicles, expected people ("not assessable here"
    outside the validated domain), the domain check, a risk overview (``overview``: a PNG data: URI from the
    risk COG's overview, only ``with_overview``) and the sha256 of its COGs. Without a finished run, ``run`` is
    None and ``no_run`` says why."""
    georef = media.georef or {}
    values = georef.get("values") or {}
    part = {"name": media.filename, "width": media.width, "height": media.height,
            "megapixels": round(media.width * media.height / 1e6, 2), "crs": values.get("crs"),
            "transform": values.get("transform"), "gsd_cm": georef.get("gsd_cm"), "gsd_from": "the geotransform",
            "run": None, "no_run": None}
    pred, result = orthomosaics.latest_run(media)
    if pred is None:
        latest = media.predictions[-1] if media.predictions else None
        why = f"its latest run is {latest.status}" if latest else "it was never run"
        if latest is not None and latest.error:
            why += f": {latest.error}"
        part["no_run"] = f"no finished run of this orthomosaic yet ({why}): no figures, no risk layer"
        return part
    shares = {int(k): float(v) for k, v in (result.get("level_shares") or {}).items()}
    uncertain = 1.0 - sum(shares.values())
    outside = (pred.domain or {}).get("in_domain") is False
    part["run"] = {"prediction_id": pred.id, "finished_at": _iso(pred.finished_at),
                   "model": {"name": pred.model_name, "version": pred.model_version, "sha256": pred.model_sha256},
                   "risk_table": result.get("risk_table"), "decision_rule": result.get("decision_rule"),
                   "buffers": result.get("buffers"), "windows": result.get("windows"),
                   "window_px": result.get("window_px"), "seen_share": result.get("seen_share")}
    part["level_shares"] = [{"level": lv.level, "name": lv.name, "share": shares.get(lv.level, 0.0)} for lv in LEVELS]
    part["uncertain_share"] = uncertain if uncertain > 1e-9 else 0.0  # the seen cells not at a probable level
    part["max_level"] = result.get("max_level")
    part["domain"] = {k: pred.domain.get(k) for k in ("in_domain", "summary", "reasons")} if pred.domain else None

    zone_list = result.get("landing_zones") or []
    part["landing_zones"] = {"count": len(zone_list), "top": [
        {"rank": rank, "lon": z.get("lon"), "lat": z.get("lat"), "x": z.get("x"), "y": z.get("y"),
         "radius_m": z.get("radius_m"), "radius_px": z.get("radius_px"), "score": z.get("score")}
        for rank, z in enumerate(zone_list, 1)]}  # the run keeps its best top_n (5), apart from each other
    found = result.get("probable_objects") or []
    top = found[:ORTHO_TOP_OBJECTS]
    lons, lats = pixel_to_wgs84(georef, media.width, media.height, [o["x"] for o in top], [o["y"] for o in top]) \
        if top else ([], [])
    listed = []
    for o, lon, lat in zip(top, lons, lats):
        listed.append({"object": o.get("kind"), "class": o.get("class"), "level": o.get("level"),
                       "lon": round(float(lon), 8), "lat": round(float(lat), 8), "area_m2": o.get("area_m2"),
                       "mean_p": o.get("mean_p"), "expected": None if outside else o.get("expected"),
                       "count_note": NOT_ASSESSABLE if outside and o.get("kind") == "person" else o.get("count_note")})
    part["probable_objects"] = {"people": sum(o.get("kind") == "person" for o in found),
                                "vehicles": sum(o.get("kind") == "vehicle" for o in found), "listed": listed,
                                "method": "probable components of a person, car or bicycle on the run's levels "
                                          "before the safety buffers (docs/geo.md)"}
    people = result.get("expected_people")
    if outside:
        part["people"] = {"people": None, "excluded": NOT_ASSESSABLE}
    elif people is None:
        part["people"] = {"people": None, "excluded": "the run kept no expected people (a run made before they were)"}
    else:
        part["people"] = {"people": people["expected"], "low": people["low"], "high": people["high"],
                          "area_km2": people["seen_km2"], "density_per_km2": people["density_per_km2"],
                          "band": density.band(people["density_per_km2"])
                          if people["density_per_km2"] is not None else None, "basis": ORTHO_PEOPLE}
    part["overview"] = ortho_overview_uri(storage, media) if with_overview else None
    part["provenance"] = {"image_sha256": media.sha256, "cogs": _cog_provenance(storage, media, pred.id)}
    return part


def _ortho_count(part: dict) -> density.ExpectedPeople | None:
    """An orthomosaic's expected people as the flight's density adds them up (None: not counted)."""
    people = part.get("people") or {}
    if people.get("people") is None or not people.get("area_km2"):
        return None
    return density.ExpectedPeople(people["people"], people["low"], people["high"],
                                  people["people"] * density.PERSON_FOOTPRINT_M2, people["area_km2"])


def _scale_text(scale: dict | None) -> str:
    return scale["label"] if scale else "no ground scale (pixels only)"


def gather(session: Session, storage: Storage, flight_id: int, media_ids: list[int] | None = None,
           table_id: int | None = None, model_card: ModelCard | None = None, zone_level: int = 2,
           radius_px: float | None = None, radius_m: float | None = None, top_n: int = 5,
           now: datetime | None = None, rule: DecisionRule | None = None, with_audit: bool = True,
           buffers: SafetyBuffers = DEFAULT_BUFFERS, with_overlays: bool = True, progress: Step | None = None) -> dict:
    """The report of ``flight_id`` (only ``media_ids`` when given) under risk table ``table_id`` (default) and
    decision ``rule`` (default: the shipped conservative rule) for overlays and landing zones; the audit
    trail only ``with_audit`` (readers the policy lets see it), else ``audit`` is None; the overlay images only
    ``with_overlays`` (a page that shows the figures alone skips encoding them; ``overlay`` is then None).
    ``progress(done, total, stage)`` is called before each media and once they are all done
    (app.services.report_progress)."""
    rule = rule if rule is not None else default_rule()
    flight = flight_service.get(session, flight_id)
    table = risk_tables.resolve(session, table_id)
    chosen = uploads(session, flight.id)  # corrected frames below
    if media_ids:
        known = {m.id for m in chosen}
        missing = [i for i in media_ids if i not in known]
        if missing:
            raise Invalid(f"media {', '.join(map(str, missing))} not in flight {flight_id}")
        chosen = [m for m in chosen if m.id in set(media_ids)]
    items, used_models, pred_ids, job_ids, people_counts, evidence = [], {}, [], [], [], []
    volume = VolumeEvidence(flight)
    step = progress or (lambda done, total, stage: None)
    for done, m in enumerate(chosen):
        step(done, len(chosen), f"{m.kind} {done + 1} of {len(chosen)}: {m.filename}")
        pred = m.predictions[-1] if m.predictions else None
        scale = ground.media_scale(m, flight)
        item = {"id": m.id, "kind": m.kind, "filename": m.filename, "mime": m.mime, "width": m.width,
                "height": m.height, "size_bytes": m.size_bytes, "sha256": m.sha256, "taken_at": m.taken_at,
                "uploaded_at": _iso(m.created_at),
                "exif": {"altitude_m": m.altitude_m, "camera": m.camera, "focal_length_mm": m.focal_length_mm},
                "scale": None if scale is None else scale.to_dict(), "scale_label": _scale_text(
                    None if scale is None else scale.to_dict()),
                "prediction": None, "level_shares": None, "shares_rule": None, "max_level": None, "person_share": None,
                "landing_zones": [], "landing_zone_search": None, "overlay": None}
        if pred is not None:
            pred_ids.append(pred.id)
            job_ids += [pred.job.id] if pred.job is not None else []
            item["prediction"] = {"id": pred.id, "status": pred.status, "model_name": pred.model_name,
                                  "model_version": pred.model_version, "model_sha256": pred.model_sha256,
                                  "mask_sha256": pred.mask_sha256, "confidence_sha256": pred.confidence_sha256,
                                  "finished_at": _iso(pred.finished_at), "error": pred.error,
                                  "probs_sha256": pred.probs_sha256, "scale": pred.scale, "domain": pred.domain}
        if m.kind == MediaKind.ORTHO:
            item["orthomosaic"] = ortho = ortho_section(storage, m, with_overlays)
            if ortho["run"] is not None:
                run_model = ortho["run"]["model"]
                used_models.setdefault(run_model["sha256"], {**run_model, "media_ids": []})["media_ids"].append(m.id)
                item["people"] = ortho["people"]
                if (count := _ortho_count(ortho)) is not None:
                    people_counts.append(count)
            volume.add(m, item, risk_cog=orthomosaics.output_path(storage, m, ortho["run"]["prediction_id"], "risk")
                       if ortho["run"] is not None else None)
            items.append(item)
            continue
        if m.kind == "video" and pred is not None:
            item["video"] = video_section(session, storage, m, scale, rule, buffers, with_overlays)
            if pred.status == JobStatus.DONE and pred.model_sha256:
                used_models.setdefault(pred.model_sha256, {"name": pred.model_name, "version": pred.model_version,
                                                          "sha256": pred.model_sha256, "media_ids": []}
                                       )["media_ids"].append(m.id)
        if pred is not None and pred.status == JobStatus.DONE and pred.class_shares and m.kind == "image":
            used_models.setdefault(pred.model_sha256, {"name": pred.model_name, "version": pred.model_version,
                                                      "sha256": pred.model_sha256, "media_ids": []}
                                   )["media_ids"].append(m.id)
            record = label_service.record_label(session, m.id)
            item["record"] = label_service.provenance(record)
            try:  # the shares of the map the overlay shows: the record, under the rule and the buffers
                got = layers.map_shares(storage, m, pred, table, rule, buffers, record)
                shares, uncertain, person, item["shares_rule"] = got.level_shares, got.uncertain, got.person_share, \
                    layers.rule_text(pred, rule, record)
            except (OSError, ValueError, cv2.error):
                summ = risk_summary(pred.class_shares, table, layers.UNREADABLE_MAP)
                shares, person, item["shares_rule"] = summ.level_shares, summ.person_share, summ.rule
                uncertain = summ.uncertain_shares
            item["level_shares"] = [{"level": lv.level, "name": lv.name, "share": shares[lv.level]} for lv in LEVELS]
            item["uncertain_share"] = float(sum(uncertain))
            present = [lv for lv, share in enumerate(shares) if share > 0]
            present += [lv for lv, share in enumerate(uncertain) if share > 0]
            item["max_level"], item["person_share"] = (max(present) if present else None), person
            try:
                params = zones.make_params(zone_level, radius_px, radius_m, None, top_n, scale)
                z = zones.media_zones(storage, m, table, params, scale, rule, buffers, record)
                item["landing_zones"], item["landing_zone_search"] = z["landing_zones"], z["landing_zone_search"]
            except (Invalid, OSError) as exc:
                item["landing_zone_search"] = {"error": getattr(exc, "detail", str(exc))}
            try:
                (ids, fixed), problem = _record_ids(storage, pred, record), None
            except (OSError, ValueError, cv2.error) as exc:
                ids, fixed, problem = None, None, f"mask unreadable: {exc}"
            item["people"] = _people(storage, pred, record, ids, fixed, problem, scale)
            if item["people"].get("people") is not None:
                people_counts.append(item["people"].pop("_count"))
            volume.add(m, item, item["people"].pop("_person", None), ids if record and record.certified else None,
                       scale.metres_per_pixel if scale else None)
            if ids is not None:
                mpp = scale.metres_per_pixel * m.width / ids.shape[1] if scale else None
                evidence.append(sora_evidence.MapEvidence(m, sheltering.shelter(ids), observation.observe(ids, mpp),
                                                          mpp, ids.shape[1], ids.shape[0]))
            if with_overlays:
                item["overlay"] = overlay_uri(storage, m, pred, table, item["landing_zones"], rule, buffers,
                                              record)
            item["buffers"] = buffers.to_dict(scale.metres_per_pixel if scale else None)
        else:
            volume.add(m, item)
        items.append(item)
    step(len(chosen), len(chosen), "reviews, corrections, audit trail and the SORA sections")
    ids = [m.id for m in chosen]
    used = [{**u, **model_lineage(session, u["sha256"])} for u in used_models.values()]
    # corrected frames of the chosen videos are reviewed and corrected like images
    frames = list(session.scalars(select(models.Media).where(
        models.Media.video_media_id.in_(ids), exists().where(models.Label.media_id == models.Media.id))
        .order_by(models.Media.id)))
    labelled = ids + [m.id for m in frames]
    reviews, corrections = reviews_for(session, labelled), corrections_for(session, labelled)
    names = {m.id: m.filename for m in chosen} | {m.id: video_runs.frame_title(session, m) for m in frames}
    frame_of = {m.id: m.video_media_id for m in frames}
    for r in (*reviews, *corrections):
        r.setdefault("filename", names.get(r.get("media_id")))
    objects = {("flight", str(flight.id)), ("risk_table", str(table.id))} | {("media", str(i)) for i in labelled}
    objects |= {("prediction", str(i)) for i in pred_ids} | {("job", str(i)) for i in job_ids}
    objects |= {("label", str(r["label_id"])) for r in corrections}
    audit = audit_for(session, objects) if with_audit else None
    generated = (now or datetime.now(UTC)).replace(microsecond=0)
    card_part = model_section(model_card, used)
    people_density = density.summary(people_counts, _person_recall(card_part))
    rule_part = {**rule.to_dict(), "sha256": digest(rule.to_dict())}
    table_part = table_section(session, table)
    zone_settings = {"max_level": zone_level, "radius_px": radius_px, "radius_m": radius_m, "top_n": top_n,
                     "default_radius": f"{zones.DEFAULT_RADIUS_M:g} m with a ground scale, else "
                                       f"{zones.DEFAULT_RADIUS_PX:g} px"}
    method = sora_evidence.Method(app.__version__, used, table_part, rule_part, buffers.name, card_part, zone_settings)
    return {
        "report_format": REPORT_FORMAT,
        "title": f"Ground-risk evidence report: flight {flight.name}",
        "scope": SCOPE,
        "generated_at": generated.isoformat(),
        "app": {"name": "groundrisk", "version": app.__version__},
        "flight": {"id": flight.id, "name": flight.name, "altitude_m": flight.altitude_m, "camera": flight.camera,
                   "sensor_width_mm": getattr(flight, "sensor_width_mm", None),
                   "focal_length_mm": getattr(flight, "focal_length_mm", None), "notes": flight.notes,
                   "created_at": _iso(flight.created_at)},
        "critical_area": flight_service.ua_critical_area(flight),
        "selection": {"media_ids": ids if media_ids else None, "media_count": len(ids)},
        "sora": sora_evidence.sora_sections(method, items, evidence, reviews, frame_of, {m.id: m for m in chosen},
                              people_density, volume.section(people_density["person_recall"])),
        "risk_table": table_part,
        "decision_rule": rule_part,
        "safety_buffers": {"name": buffers.name, "metres": {str(k): v for k, v in buffers.metres.items()},
                           "fallback_px": {str(k): v for k, v in buffers.fallback_px.items()}},
        "models_used": used,
        "model_card": card_part,
        "people_density": people_density,
        "zone_settings": zone_settings,
        "media": items,
        "reviews": reviews,
        "corrections": corrections,
        "review_tables_present": hasattr(models, "Label"),
        "audit": audit,
        "audit_chain": audit_service.chain_head(session),  # a second record of the trail's head (verify_hashes)
        "levels": [{"level": lv.level, "name": lv.name, "color": list(lv.color), "definition": lv.definition}
                   for lv in LEVELS],
    }


def record_issued_pdf(session: Session, report: dict, pdf: bytes, *, actor: str) -> str:
    """Audit the issue of a report PDF (its sha256 and the signed report's digest) so that the exact file can be
    recognised later (:func:`issued_pdf`); the audit trail's hash chain keeps the record unchanged. Returns the
    PDF's sha256."""
    sha = hashlib.sha256(pdf).hexdigest()
    audit.record(session, actor=actor, action="report.issue", object_type="flight", object_id=report["flight"]["id"],
                 detail={"format": "pdf", "pdf_sha256": sha,
                         "signed_sha256": (report.get("signature") or {}).get("signed_sha256"),
                         "media_count": report["selection"]["media_count"]})
    session.commit()
    return sha


def issued_pdf(session: Session, pdf_sha256: str) -> dict | None:
    """When, by whom and for which flight this installation issued the PDF of ``pdf_sha256``, or None; with
    ``superseded_by`` the newest report PDF issued for that flight since (its issue event id as ``report``,
    when, by whom), None while it is the newest (issue 38)."""
    issues = select(models.AuditEvent).where(models.AuditEvent.action == "report.issue")
    event = session.scalars(issues.where(models.AuditEvent.detail["pdf_sha256"].as_string() == pdf_sha256)
                            .order_by(models.AuditEvent.id)).first()
    if event is None:
        return None
    later = session.scalars(issues.where(models.AuditEvent.object_type == event.object_type,
                                         models.AuditEvent.object_id == event.object_id,
                                         models.AuditEvent.id > event.id,
                                         models.AuditEvent.detail["pdf_sha256"].as_string() != pdf_sha256)
                            .order_by(models.AuditEvent.id.desc())).first()
    return {"at": _iso(event.at), "actor": event.actor, "flight_id": int(event.object_id), "event_id": event.id,
            "signed_sha256": event.detail.get("signed_sha256"),
            "superseded_by": {"report": later.id, "at": _iso(later.at), "actor": later.actor} if later else None}


def open_work(report: dict) -> list[dict]:
    """The report's media whose newest label version is still open (draft or submitted, not yet reviewed): the
    corrections a regulator should know are pending. From ``report["corrections"]``, newest version first."""
    newest: dict[int, dict] = {}
    for c in report.get("corrections") or []:
        if c["media_id"] not in newest or c["label_version"] > newest[c["media_id"]]["label_version"]:
            newest[c["media_id"]] = c
    names = {m["id"]: m["filename"] for m in report.get("media") or []}
    return [{**c, "filename": c.get("filename") or names.get(c["media_id"], f"media {c['media_id']}")}
            for c in sorted(newest.values(), key=lambda c: c["created_at"] or "", reverse=True)
            if c["status"] in ("draft", "submitted")]


def model_lineage(session: Session, sha256: str) -> dict:
    """Where a model that made predictions came from: ``source`` (``file``, ``retrain``, or None when it is not a
    registered version) and, for a retrained one, ``retrain``: its parent and the verdict of its held-out
    comparison (app.services.retraining.verdict), which a reader of the evidence must see."""
    row = session.scalars(select(models.ModelVersion).where(models.ModelVersion.sha256 == sha256)).first()
    if row is None:
        return {"source": None}
    if row.source != "retrain":
        return {"source": row.source}
    parent = session.get(models.ModelVersion, row.parent_id) if row.parent_id else None
    return {"source": row.source, "retrain": {"parent": f"{parent.name} {parent.version}" if parent else None,
                                              "verdict": verdict(row.metrics or {})}}


def provenance_overview(session: Session) -> list[dict]:
    """Per flight, for the regulator page: media counts, models used, default table, reviewers."""
    default = risk_tables.resolve(session)
    out = []
    for f in session.scalars(select(models.Flight).order_by(models.Flight.id.desc())):
        listed = uploads(session, f.id)
        ids = [m.id for m in listed]
        preds = [m.predictions[-1] for m in listed if m.predictions]
        used: dict[str, dict] = {}
        for p in preds:
            if p.status == JobStatus.DONE and p.model_sha256:
                if p.model_sha256 not in used:  # one lineage lookup per model, not per prediction
                    used[p.model_sha256] = {"name": p.model_name, "version": p.model_version,
                                            "sha256": p.model_sha256, "count": 0,
                                            **model_lineage(session, p.model_sha256)}
                used[p.model_sha256]["count"] += 1
        reviewers = sorted({r["reviewer"] for r in reviews_for(session, ids) if r.get("reviewer")})
        out.append({"id": f.id, "name": f.name, "created_at": _iso(f.created_at), "media_count": len(ids),
                    JobStatus.DONE: sum(p.status == JobStatus.DONE for p in preds), "models": list(used.values()),
                    "table": {"id": default.id, "name": default.name, "version": default.version},
                    "reviewers": reviewers, "altitude_m": f.altitude_m, "camera": f.camera})
    return out


def _stored_sha256(path: Path) -> str | None:
    """The sha256 of the stored file at ``path`` read now (no cache: a check must read the bytes), None when
    it is missing."""
    try:
        return sha256_file(path)
    except OSError:
        return None


def verify_hashes(session: Session, storage: Storage, report: dict) -> tuple[list[str], int]:
    """(what no longer matches, how many hashes were checked) for a report's inputs, output maps, models, risk
    table and decision rule against the database, and an orthomosaic's COGs against the files in the store
    (hashed again now)."""
    problems, checked = [], 0

    def check(what: str, named: object, actual: object, where: str = "the database") -> None:
        nonlocal checked
        if named is None:
            return
        checked += 1
        if named != actual:
            problems.append(f"{what}: the report names {str(named)[:16]}…, {where} has "
                            f"{str(actual)[:16] + '…' if actual else 'nothing'}")

    def cogs(media: models.Media | None, ortho: dict) -> None:  # an orthomosaic section's run and its COGs
        run = part(ortho.get("run"))
        pred_id = run.get("prediction_id")
        if media is None or not isinstance(pred_id, int) or isinstance(pred_id, bool):
            return
        pred = get_row(session, models.Prediction, pred_id)
        check(f"orthomosaic {media.id} run {pred_id} model", part(run.get("model")).get("sha256"),
              pred.model_sha256 if pred is not None and pred.media_id == media.id else None)
        named = part(part(ortho.get("provenance")).get("cogs"))
        for layer in orthomosaics.LAYERS:
            check(f"orthomosaic {media.id} run {pred_id} {layer} COG", part(named.get(layer)).get("sha256"),
                  _stored_sha256(orthomosaics.output_path(storage, media, pred_id, layer)), "the store")

    def part(value: object) -> dict:  # a part of a report sent back: whatever it holds, never a 500
        return value if isinstance(value, dict) else {}

    media_list = report.get("media")
    for item in map(part, media_list if isinstance(media_list, list) else []):
        media = get_row(session, models.Media, item.get("id"))
        check(f"media {item.get('id')} ({item.get('filename')})", item.get("sha256"), media.sha256 if media else None)
        named = part(item.get("prediction"))
        pred = get_row(session, models.Prediction, named.get("id"))
        for key in ("mask_sha256", "confidence_sha256", "probs_sha256", "model_sha256"):
            check(f"prediction {named.get('id')} {key}", named.get(key), getattr(pred, key, None) if pred else None)
        cogs(media, part(item.get("orthomosaic")))
    table = part(report.get("risk_table"))
    stored = risk_tables.find(session, table.get("id"))
    check(f"risk table {table.get('id')}", table.get("levels_sha256"), digest(list(stored.levels)) if stored else None)
    rule = part(report.get("decision_rule"))
    try:
        known = rule_by_name(rule.get("name", "")).to_dict()
    except (KeyError, ValueError, TypeError):
        known = None
    check(f"decision rule {rule.get('name')}", rule.get("sha256"), digest(known) if known else None)
    if isinstance(part(report.get("audit_chain")).get("head_id"), int):
        checked += 1
        if problem := audit_service.head_problem(session, report["audit_chain"]):
            problems.append(problem)
    return problems, checked
