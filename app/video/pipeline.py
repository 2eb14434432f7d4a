"""A whole video through the risk pipeline, the frame loop: probe, sample, segment, remember, annotate, write.

:func:`process_video` is made for a background job:

- ``on_frame(done, total, frame_result)`` is called after each frame (``done`` counts sampled frames, 1..total);
- ``should_cancel()`` is polled before each frame; a cancelled run keeps its finished frames and returns a
  summary with ``status == "cancelled"``;
- ``resume_from=k`` continues a cancelled or crashed run in the same ``out_dir`` after its first ``k`` frames.

Durability (:mod:`app.video.segments`): annotated frames are encoded in short MP4 segments (``chunk_frames``
each) under ``out_dir/.video-work``, committed atomically with their per-frame results. A resumed run starts at
``min(resume_from, frames committed)`` (rounded down to a segment start) and first replays the previous
``memory.window`` frames through the risk memory, so its output is what an uninterrupted run gives. If the
settings differ from the interrupted run's (another model, rate, range, table, memory ...) it starts over.

Finished outputs in ``out_dir`` (each written to a temporary name, then ``os.replace``):
``annotated.mp4`` (H.264 yuv420p, plays at the sampling rate, so in real time), ``shares.csv`` and
``shares.json`` (per-frame level shares, raw and remembered, and the run's summary).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from app.ml.segmenter import Segmenter
from app.prediction import assess, plan_for
from app.risk.decision import ARGMAX, DecisionRule, effective_levels
from app.risk.maps import level_shares
from app.risk.scale import GroundScale
from app.risk.tables import RiskTable
from app.risk.taxonomy import NUM_LEVELS
from app.video.memory import RiskMemory
from app.video.probe import VideoError, VideoInfo, probe_video
from app.video.sampling import DEFAULT_RATE_FPS, iter_frames, sample_times
from app.video.segments import CSV_NAME, JSON_NAME, VIDEO_NAME, SegmentStore, file_id, shares_csv, write_atomic
from app.video.writer import compose_frame

DEFAULT_WINDOW = 6  # sampled frames: 3 s at the default 2 frames/s
_DEFAULT = object()


@dataclass
class FrameResult:
    position: int  # 0-based among the sampled frames
    index: int  # frame index in the video
    t_s: float
    raw_shares: list[float]  # uncertain pixels counted at the level they are treated as (effective levels)
    raw_max: int
    remembered_shares: list[float] | None = None
    remembered_max: int | None = None
    aligned: bool | None = None  # None: no memory, or nothing to align to yet
    inliers: int | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    domain: dict | None = None  # the frame's validated-domain check (app/ml/domain.py)
    # in-memory only (not in the CSV/JSON): for live previews
    risk: np.ndarray | None = field(default=None, repr=False)
    remembered: np.ndarray | None = field(default=None, repr=False)
    annotated: np.ndarray | None = field(default=None, repr=False)
    rgb: np.ndarray | None = field(default=None, repr=False)  # the decoded frame
    class_ids: np.ndarray | None = field(default=None, repr=False)
    confidence: np.ndarray | None = field(default=None, repr=False)
    probs: np.ndarray | None = field(default=None, repr=False)  # (C, h, w) class probabilities

    def to_dict(self) -> dict:
        return {
            "position": self.position, "index": self.index, "t_s": round(self.t_s, 4),
            "raw_max": self.raw_max, "raw_shares": [round(s, 6) for s in self.raw_shares],
            "remembered_max": self.remembered_max,
            "remembered_shares": None if self.remembered_shares is None
            else [round(s, 6) for s in self.remembered_shares],
            "aligned": self.aligned, "inliers": self.inliers,
            "timings_ms": {k: round(v, 1) for k, v in self.timings_ms.items()},
            "domain": self.domain,
        }


def _max_level(risk: np.ndarray) -> int:
    return int(risk[risk < NUM_LEVELS].max(initial=0))


def _aggregate(frames: list[dict], key: str) -> dict | None:
    rows = [f[f"{key}_shares"] for f in frames if f[f"{key}_shares"] is not None]
    if not rows:
        return None
    arr = np.array(rows)
    peaks = [f[f"{key}_max"] for f in frames]
    return {"mean_shares": {str(lv): round(float(v), 6) for lv, v in enumerate(arr.mean(axis=0))},
            "max_shares": {str(lv): round(float(v), 6) for lv, v in enumerate(arr.max(axis=0))},
            "max_level": int(max(peaks)),
            "frames_at_level": {str(lv): int(sum(p == lv for p in peaks)) for lv in range(NUM_LEVELS)}}


def domain_summary(frames: list[dict]) -> dict | None:
    """The video's validated-domain check: frames checked, frames outside and their first reasons."""
    checks = [f["domain"] for f in frames if f.get("domain")]
    if not checks:
        return None
    outside = [c for c in checks if c["in_domain"] is False]
    text = (f"{len(outside)} of {len(checks)} frames outside the validated domain"
            + (f" (e.g. {outside[0]['reasons'][0]})" if outside else ""))
    return {"frames": len(checks), "frames_outside": len(outside), "in_domain": not outside,
            "max_score": max(c["score"] for c in checks), "summary": text}


# --- the run ------------------------------------------------------------------------------------------------

def process_video(
    path: str | Path,
    segmenter: Segmenter,
    table: RiskTable,
    out_dir: str | Path,
    rate_fps: float | None = DEFAULT_RATE_FPS,
    start_s: float | None = None,
    end_s: float | None = None,
    memory: RiskMemory | None = _DEFAULT,  # type: ignore[assignment]
    on_frame: Callable[[int, int, FrameResult], None] | None = None,
    should_cancel: Callable[[], bool] | None = None,
    resume_from: int = 0,
    max_duration_s: float | None = None,
    alpha: float = 0.45,
    max_width: int = 1920,
    chunk_frames: int = 16,
    info: VideoInfo | None = None,
    scale: GroundScale | None = None,
    rule: DecisionRule = ARGMAX,
    max_pixels: int | None = None,
) -> dict:
    """Analyse the sampled frames of ``path`` and write ``annotated.mp4``, ``shares.csv``, ``shares.json``.

    ``rate_fps``: frames per second of video to analyse (``None``: every frame); ``start_s``/``end_s``: the
    time range. ``scale``: the frames' ground scale, for the segmenter's scale-aware plan (recorded as
    ``scale`` in the summary). ``rule``: the decision rule the frames' risk levels (shares, memory, annotated
    video) are decided by (recorded as ``decision_rule``). ``max_pixels``: the largest frame (every decoded frame
    is checked, a frame size that changes refused: :class:`VideoError`). ``memory``: a :class:`RiskMemory` (reset here;
    default ``RiskMemory(DEFAULT_WINDOW)``) or
    ``None`` for raw risk only. Raises :class:`VideoError` for an unusable video. Returns the summary (also in
    ``shares.json``) with ``status`` ``"done"`` or ``"cancelled"`` and ``done``/``total`` frame counts.
    """
    t_start = time.perf_counter()
    path, out_dir = Path(path), Path(out_dir)
    if memory is _DEFAULT:
        memory = RiskMemory(DEFAULT_WINDOW)
    info = info or probe_video(path, max_duration_s, max_pixels=max_pixels)
    try:
        samples = sample_times(info, rate_fps, start_s, end_s)
    except ValueError as e:
        raise VideoError(f"{path.name}: {e}") from None
    total = len(samples)
    out_fps = info.fps if rate_fps is None or rate_fps >= info.fps else float(rate_fps)
    card = segmenter.card
    settings = {
        "source": file_id(path), "samples": hashlib.sha256(json.dumps(samples).encode()).hexdigest(),
        "rate_fps": rate_fps, "start_s": start_s, "end_s": end_s,
        "model": {"name": card.name, "version": card.version, "sha256": card.sha256, "size_policy": segmenter.policy},
        "risk_table": table.to_dict(),
        "scale": plan_for(segmenter, info.width, info.height, scale).to_dict(),
        "decision_rule": rule.to_dict(),
        "memory": memory.settings() if memory is not None else None, "alpha": alpha, "max_width": max_width,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    store = SegmentStore(out_dir, settings, int(resume_from), out_fps, chunk_frames)
    start = store.committed
    replay_from = max(0, start - memory.window) if memory is not None else start
    if memory is not None:
        memory.reset()
    label = f"remembered ({memory.window} frames, decay {memory.decay:g})" if memory is not None else ""

    cancelled, done = False, start
    t_frames = time.perf_counter()
    try:
        wanted = [i for i, _ in samples[replay_from:]] if start < total else []
        with closing(iter_frames(path, wanted, max_pixels=max_pixels)) as frames_in:
            for pos, (index, t_s, rgb) in enumerate(frames_in, start=replay_from):
                if pos >= start and should_cancel is not None and should_cancel():
                    cancelled = True
                    break
                t0 = time.perf_counter()
                res = assess(rgb, segmenter, table, scale, rule)
                treated = effective_levels(res.risk)  # uncertain pixels at the level they are treated as
                timings = dict(res.timings_ms)
                remembered = None
                if memory is not None:
                    t1 = time.perf_counter()
                    remembered = memory.update(treated, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
                    timings["memory"] = (time.perf_counter() - t1) * 1e3
                if pos < start:
                    continue  # replay: only the memory needed this frame
                t2 = time.perf_counter()
                canvas = compose_frame(rgb, res.risk, t_s, index, remembered, max_width, alpha, label)
                store.write(pos, canvas)
                timings["annotate"] = (time.perf_counter() - t2) * 1e3
                timings["total"] = (time.perf_counter() - t0) * 1e3
                last = memory.last if memory is not None else None
                fr = FrameResult(
                    pos, index, t_s, level_shares(treated), _max_level(treated),
                    level_shares(remembered) if remembered is not None else None,
                    _max_level(remembered) if remembered is not None else None,
                    None if last is None else last.homography is not None, None if last is None else last.inliers,
                    timings, res.domain.to_dict() if res.domain else None, res.risk, remembered, canvas, rgb=rgb,
                    class_ids=res.class_ids, confidence=res.confidence, probs=res.probs,
                )
                done = pos + 1
                store.add(fr.to_dict())
                if on_frame is not None:
                    on_frame(done, total, fr)
    finally:
        store.commit()
    elapsed = time.perf_counter() - t_frames
    summary = {
        "status": "cancelled" if cancelled else "done", "done": done, "total": total, "resumed_from": start,
        "video": {k: v for k, v in info.to_dict().items() if k != "path"},  # no server path in what is shown
        "output_fps": out_fps,
        "settings": {k: v for k, v in settings.items() if k not in ("source", "samples", "risk_table")}
        | {"risk_table": {"name": table.name, "version": table.version}},
        "processing": {"frames": done - start, "seconds": round(elapsed, 3),
                       "frames_per_s": round((done - start) / elapsed, 3) if elapsed > 0 and done > start else None},
    }
    if cancelled:
        return summary
    if done < total:
        raise VideoError(f"{path.name}: decoding ended after {done} of {total} sampled frames")
    frames = store.frames()
    store.concat(out_dir / VIDEO_NAME)
    write_atomic(out_dir / CSV_NAME, shares_csv(frames))
    summary |= {
        "raw": _aggregate(frames, "raw"), "remembered": _aggregate(frames, "remembered"),
        "domain": domain_summary(frames),
        "files": {"video": VIDEO_NAME, "csv": CSV_NAME, "json": JSON_NAME},
    }
    summary["processing"]["total_seconds"] = round(time.perf_counter() - t_start, 3)
    write_atomic(out_dir / JSON_NAME, (json.dumps({**summary, "frames": frames}, indent=1) + "\n").encode())
    store.remove()
    return summary
