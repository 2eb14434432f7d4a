"""The durable half of a video run: its annotated frames on disk in short MP4 segments, resumable, and its
finished outputs.

A :class:`SegmentStore` keeps a run's work under ``out_dir/.video-work``: ``settings.json`` (what the run
analyses and how: a resumed run with other settings starts over), and per committed segment ``seg_<first
position>.mp4`` plus ``seg_<first position>.json`` (its per-frame results, the commit marker), each written
atomically (a temporary name, then ``os.replace``) when the segment fills, when the run is cancelled and when it
stops on an error. Only segments forming a contiguous run from position 0 count; a resumed run keeps those that
end at or before the frame it resumes from and removes everything else.

The finished outputs in ``out_dir``: ``annotated.mp4`` (the segments joined by :meth:`SegmentStore.concat`),
``shares.csv`` (:func:`shares_csv`) and ``shares.json``, each written with :func:`write_atomic`.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
from pathlib import Path

import av
import numpy as np

from app.risk.taxonomy import NUM_LEVELS
from app.video.writer import AnnotatedVideoWriter

WORK_DIR = ".video-work"
VIDEO_NAME, CSV_NAME, JSON_NAME = "annotated.mp4", "shares.csv", "shares.json"

Segment = tuple[int, list[dict], Path]
"""A committed segment: (first position, its frames' dicts, its MP4)."""


def write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def file_id(path: Path) -> dict:
    """What identifies a source file across a resume: name, size and modification time."""
    st = path.stat()
    return {"name": path.name, "size": st.st_size, "mtime_ns": st.st_mtime_ns}


class SegmentStore:
    """The committed segments of one run and the segment being written (``write`` a frame's image, then ``add``
    its results; ``commit`` at the end, also after an error)."""

    def __init__(self, out_dir: Path, settings: dict, resume_from: int, fps: float, chunk_frames: int):
        self.work = out_dir / WORK_DIR
        self.segments = _prepare(self.work, settings, resume_from)
        self.fps, self.chunk_frames = fps, chunk_frames
        self._writer: AnnotatedVideoWriter | None = None
        self._pending: list[dict] = []

    @property
    def committed(self) -> int:
        """Frames in the committed segments: the position a resumed run starts at."""
        return sum(len(f) for _, f, _ in self.segments)

    def write(self, position: int, canvas: np.ndarray) -> None:
        """The annotated image of the frame at ``position`` into the segment being written."""
        if self._writer is None:
            self._writer = AnnotatedVideoWriter(self.work / f"part_{position:06d}.mp4", canvas.shape[1],
                                                canvas.shape[0], self.fps)
        self._writer.write(canvas)

    def add(self, frame: dict) -> None:
        """The results of the frame just written; commits the segment when it has ``chunk_frames``."""
        self._pending.append(frame)
        if len(self._pending) >= self.chunk_frames:
            self.commit()

    def commit(self) -> None:
        """Close the segment being written and keep it with its results (dropped where they disagree)."""
        if self._writer is None:
            return
        self._writer.close()
        part, pending = self._writer.path, self._pending
        if pending and self._writer.frames == len(pending):
            name = f"seg_{pending[0]['position']:06d}"
            os.replace(part, self.work / f"{name}.mp4")
            write_atomic(self.work / f"{name}.json", json.dumps({"frames": pending}).encode())
            self.segments.append((pending[0]["position"], pending, self.work / f"{name}.mp4"))
        else:
            part.unlink(missing_ok=True)
        self._writer, self._pending = None, []

    def frames(self) -> list[dict]:
        """Every committed frame's results, in order."""
        return [f for _, fs, _ in self.segments for f in fs]

    def concat(self, dest: Path) -> None:
        """The committed segments joined into ``dest``."""
        _concat([mp4 for _, _, mp4 in self.segments], dest, self.fps)

    def remove(self) -> None:
        """The work directory, once the outputs are written."""
        shutil.rmtree(self.work, ignore_errors=True)


def _segments(work: Path) -> list[Segment]:
    """Committed segments forming a contiguous run from position 0: (start, frame dicts, mp4 path)."""
    found = []
    for meta in sorted(work.glob("seg_*.json")):
        try:
            frames = json.loads(meta.read_text())["frames"]
        except (OSError, ValueError, KeyError):
            continue
        mp4 = meta.with_suffix(".mp4")
        if frames and mp4.is_file():
            found.append((frames[0]["position"], frames, mp4))
    run, expected = [], 0
    for start, frames, mp4 in sorted(found, key=lambda s: s[0]):
        if start != expected:
            break
        run.append((start, frames, mp4))
        expected += len(frames)
    return run


def _prepare(work: Path, settings: dict, resume_from: int) -> list[Segment]:
    """Segments to keep (possibly none); everything else in ``work`` is removed."""
    keep: list[Segment] = []
    if resume_from > 0 and (work / "settings.json").is_file():
        try:
            same = json.loads((work / "settings.json").read_text()) == settings
        except ValueError:
            same = False
        if same:
            for seg in _segments(work):
                if seg[0] + len(seg[1]) > resume_from:
                    break
                keep.append(seg)
    kept = {p for _, _, mp4 in keep for p in (mp4, mp4.with_suffix(".json"))}
    if work.is_dir():
        for p in work.iterdir():
            if p not in kept:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    work.mkdir(parents=True, exist_ok=True)
    write_atomic(work / "settings.json", json.dumps(settings, sort_keys=True).encode())
    return keep


def _concat(parts: list[Path], dest: Path, fps: float) -> None:
    """Join H.264 MP4 segments by remuxing (no re-encoding); re-encode if their parameters differ."""
    tmp = dest.with_name(dest.name + ".tmp")
    if len(parts) == 1:
        shutil.copyfile(parts[0], tmp)
        os.replace(tmp, dest)
        return
    inputs = [av.open(str(p)) for p in parts]
    try:
        extra = {c.streams.video[0].codec_context.extradata for c in inputs}
        if len(extra) == 1:
            with av.open(str(tmp), "w", format="mp4", options={"movflags": "+faststart"}) as out:
                ostream = out.add_stream_from_template(inputs[0].streams.video[0])
                offset_s, last_dts = 0.0, None
                for c in inputs:
                    s = c.streams.video[0]
                    off = round(offset_s / s.time_base)
                    for pkt in c.demux(s):
                        if pkt.dts is None:
                            continue
                        pkt.pts, pkt.dts = pkt.pts + off, pkt.dts + off
                        if last_dts is not None and pkt.dts <= last_dts:
                            # a segment with B-frames starts decoding before its first frame is shown; after a
                            # short one without (a resumed run's first part) that overlaps: decode just later
                            pkt.dts = last_dts + 1
                        last_dts = pkt.dts
                        pkt.stream = ostream
                        out.mux(pkt)
                    offset_s += s.frames / fps
        else:
            first = inputs[0].streams.video[0]
            with AnnotatedVideoWriter(tmp, first.width, first.height, fps) as w:
                for c in inputs:
                    for frame in c.decode(c.streams.video[0]):
                        w.write(frame.to_ndarray(format="rgb24"))
    finally:
        for c in inputs:
            c.close()
    os.replace(tmp, dest)


def shares_csv(frames: list[dict]) -> bytes:
    """``shares.csv``: one row per sampled frame, its raw and remembered max level and level shares."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    levels = range(NUM_LEVELS)
    w.writerow(["position", "frame_index", "t_s", "raw_max_level", "remembered_max_level", "aligned", "inliers",
                *[f"raw_share_{lv}" for lv in levels], *[f"remembered_share_{lv}" for lv in levels]])
    for f in frames:
        mem = f["remembered_shares"] or [""] * NUM_LEVELS
        w.writerow([f["position"], f["index"], f"{f['t_s']:.4f}", f["raw_max"],
                    "" if f["remembered_max"] is None else f["remembered_max"],
                    "" if f["aligned"] is None else int(f["aligned"]), "" if f["inliers"] is None else f["inliers"],
                    *[f"{s:.6f}" for s in f["raw_shares"]], *[s if s == "" else f"{s:.6f}" for s in mem]])
    return buf.getvalue().encode()
