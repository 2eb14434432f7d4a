"""Which frames to analyse, and decoding them in one sequential pass.

Sampling assumes the nominal (constant) frame rate of :class:`VideoInfo`: frame ``i`` is shown from
``i / fps``. At a chosen ``rate_fps`` the sample times are ``start, start + 1/rate, ...`` inside the half-open
range ``[start_s, end_s)``, and each takes the frame on screen at that time (``floor(t * fps)``); a rate at
or above the video's own gives every frame. ``rate_fps=None`` means every frame shown during the range.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from pathlib import Path

import av
import numpy as np

from app.video.probe import FrameSizes, VideoError, VideoInfo

DEFAULT_RATE_FPS = 2.0
_EPS = 1e-6


def sample_times(info: VideoInfo, rate_fps: float | None = DEFAULT_RATE_FPS, start_s: float | None = None,
                 end_s: float | None = None) -> list[tuple[int, float]]:
    """``[(frame_index, t_s), ...]`` in increasing order; ``t_s`` is the frame's nominal time ``index / fps``."""
    start = 0.0 if start_s is None else float(start_s)
    end = info.duration_s if end_s is None else min(float(end_s), info.duration_s)
    if start < 0:
        raise ValueError(f"start_s must be >= 0, got {start_s}")
    if start >= info.duration_s:
        raise ValueError(f"start_s {start:g} s is at or after the end of the video ({info.duration_s:g} s)")
    if end <= start:
        raise ValueError(f"end_s ({end_s}) must be after start_s ({start:g})")
    first = math.floor(start * info.fps + _EPS)  # the frame on screen at start_s
    last = min(info.frame_count - 1, math.ceil(end * info.fps - _EPS) - 1)  # the last one shown before end_s
    if rate_fps is None or rate_fps >= info.fps:
        indices = list(range(first, last + 1))
    else:
        if rate_fps <= 0:
            raise ValueError(f"rate_fps must be > 0, got {rate_fps}")
        indices = []
        k = 0
        while (t := start + k / rate_fps) < end - _EPS:
            i = min(last, math.floor(t * info.fps + _EPS))
            if not indices or i > indices[-1]:
                indices.append(i)
            k += 1
    return [(i, i / info.fps) for i in indices if first <= i <= last]


def iter_frames(path: str | Path, indices: Iterable[int], threads: bool = True,
                max_pixels: int | None = None) -> Iterator[tuple[int, float, np.ndarray]]:
    """Decode ``path`` once from the start and yield ``(index, t_s, rgb)`` for each wanted frame index.

    ``index`` counts decoded frames from 0 (presentation order); ``t_s`` is the frame's presentation time
    relative to the first frame (``index / fps`` when the stream has no timestamps). Frames that are not
    wanted are decoded but not converted; decoding stops after the last wanted index. No seeking is done, so
    the result is exact whatever the keyframe spacing. Every decoded frame, wanted or not, is checked before it
    is converted (``probe.FrameSizes``: at most ``max_pixels``, and the first frame's size): a
    :class:`VideoError` otherwise.
    """
    wanted = sorted(set(int(i) for i in indices))
    if not wanted:
        return
    want, last = set(wanted), wanted[-1]
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as e:
        raise VideoError(f"{Path(path).name}: not a readable video ({e.strerror or e})") from None
    with container:
        stream = container.streams.video[0]
        if threads:
            stream.thread_type = "AUTO"
        rate = float(stream.average_rate or stream.guessed_rate or 0) or None
        tb = float(stream.time_base) if stream.time_base else None
        t0, sizes = None, FrameSizes(Path(path).name, max_pixels)
        for index, frame in enumerate(container.decode(stream)):
            sizes.check(index, frame)
            if frame.pts is not None and tb is not None:
                t0 = frame.pts if t0 is None else t0
                t = (frame.pts - t0) * tb
            else:
                t = index / rate if rate else 0.0
            if index in want:
                yield index, float(t), frame.to_ndarray(format="rgb24")
            if index >= last:
                return
