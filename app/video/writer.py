"""Browser-playable annotated video: H.264 (libx264) yuv420p in MP4 through PyAV, and the frame annotation.

OpenCV's writer has no H.264 encoder here and MPEG-4 Part 2 (``mp4v``) does not play in browsers, so
encoding goes through PyAV. yuv420p needs even dimensions: odd sizes are cropped by one pixel.
``+faststart`` puts the index first so a browser can start playing before the whole file arrives.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

from app.risk.render import colorize_levels, legend_image, overlay
from app.risk.taxonomy import IGNORE_INDEX

HEADER_H = 28
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _fps_fraction(fps: float) -> Fraction:
    return Fraction(fps).limit_denominator(1001)


class AnnotatedVideoWriter:
    """``with AnnotatedVideoWriter(path, w, h, fps) as out: out.write(rgb)`` -> an H.264 yuv420p MP4."""

    def __init__(self, path: str | Path, width: int, height: int, fps: float, crf: int = 23,
                 preset: str = "veryfast", threads: int = 0):
        if width < 2 or height < 2 or fps <= 0:
            raise ValueError(f"bad video size/rate {width}x{height} @ {fps}")
        self.path, self.fps = Path(path), fps
        self.width, self.height = width - width % 2, height - height % 2
        self.frames = 0
        self._container = av.open(str(self.path), mode="w", format="mp4", options={"movflags": "+faststart"})
        self._stream = self._container.add_stream("libx264", rate=_fps_fraction(fps))
        self._stream.width, self._stream.height, self._stream.pix_fmt = self.width, self.height, "yuv420p"
        self._stream.options = {"crf": str(crf), "preset": preset}
        self._stream.codec_context.thread_count = threads

    def write(self, rgb: np.ndarray) -> None:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB frame, got {rgb.shape} {rgb.dtype}")
        if rgb.shape[0] < self.height or rgb.shape[1] < self.width:
            raise ValueError(f"frame {rgb.shape[1]}x{rgb.shape[0]} smaller than the video {self.width}x{self.height}")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb[: self.height, : self.width]), format="rgb24")
        frame.pts = self.frames
        frame.time_base = Fraction(1) / _fps_fraction(self.fps)
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._container is None:
            return
        try:
            for packet in self._stream.encode():
                self._container.mux(packet)
        finally:
            self._container.close()
            self._container = None

    def __enter__(self) -> AnnotatedVideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def risk_overlay(rgb: np.ndarray, risk: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """The frame with its risk levels blended over it (ignore pixels left as they are)."""
    colors = colorize_levels(risk)
    out = overlay(rgb, colors, alpha)
    ignore = risk == IGNORE_INDEX
    if ignore.any():
        out[ignore] = rgb[ignore]
    return out


def _put_text(img: np.ndarray, text: str, org: tuple[int, int], scale: float, color=(255, 255, 255)) -> None:
    cv2.putText(img, text, org, _FONT, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, color, 1, cv2.LINE_AA)


def _paste_legend(panel: np.ndarray, legend: np.ndarray) -> None:
    h, w = panel.shape[:2]
    lh, lw = legend.shape[:2]
    scale = min(1.0, 0.45 * h / lh, 0.4 * w / lw)
    if scale < 1.0:
        legend = cv2.resize(legend, (max(1, int(lw * scale)), max(1, int(lh * scale))), interpolation=cv2.INTER_AREA)
        lh, lw = legend.shape[:2]
    y, x = h - lh - 6, 6
    if y < 0 or lw + x > w:
        return
    roi = panel[y : y + lh, x : x + lw]
    panel[y : y + lh, x : x + lw] = cv2.addWeighted(roi, 0.15, legend, 0.85, 0.0)


_LEGEND = None


def legend() -> np.ndarray:
    global _LEGEND
    if _LEGEND is None:
        _LEGEND = legend_image("risk", row_h=18, width=230)
    return _LEGEND


def compose_frame(rgb: np.ndarray, risk: np.ndarray, t_s: float, frame_index: int,
                  remembered: np.ndarray | None = None, max_width: int = 1920, alpha: float = 0.45,
                  memory_label: str = "remembered") -> np.ndarray:
    """One annotated video frame: a header with the timestamp, the raw risk overlay, and (when
    ``remembered`` is given) the remembered risk overlay beside it; a legend in the first panel.
    Panels are scaled down so the whole frame is at most ``max_width`` wide; both dimensions are even."""
    panels = [("raw risk", risk)] + ([(memory_label, remembered)] if remembered is not None else [])
    h, w = risk.shape
    scale = min(1.0, max_width / (w * len(panels)))
    pw, ph = max(2, int(w * scale) // 2 * 2), max(2, int(h * scale) // 2 * 2)
    small = rgb if (pw, ph) == (w, h) else cv2.resize(rgb, (pw, ph), interpolation=cv2.INTER_AREA)
    canvas = np.zeros((HEADER_H + ph, pw * len(panels), 3), np.uint8)
    canvas[:HEADER_H] = (32, 32, 32)
    for k, (label, levels) in enumerate(panels):
        lv = levels if (pw, ph) == (w, h) else cv2.resize(levels, (pw, ph), interpolation=cv2.INTER_NEAREST)
        panel = risk_overlay(small, lv, alpha)
        if k == 0:
            _paste_legend(panel, legend())
        _put_text(panel, label, (8, 20), 0.55)
        canvas[HEADER_H:, k * pw : (k + 1) * pw] = panel
    _put_text(canvas, f"t = {t_s:.2f} s   frame {frame_index}", (8, HEADER_H - 9), 0.5, (255, 255, 160))
    return canvas
