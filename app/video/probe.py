"""What a video file is (codec, size, fps, frame count, duration), checked by actually decoding it.

:func:`probe_video` refuses, with a :class:`VideoError` naming the file and the problem, anything that
cannot be used: not a video, empty, no video stream, no decodable frame, no frame rate, longer than
allowed, or a container that claims more frames than the file holds (a truncated upload).

Frame count: the container's figure is trusted only when demuxing the whole stream (cheap: packets are
read, not decoded) finds the same number of packets. When the container gives no figure (common in
MKV/AVI/WebM) the packet count is used; when the two disagree, frames are decoded and counted.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from fractions import Fraction
from pathlib import Path

import av

from app.errors import DomainError

EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")


def is_video_name(filename: str) -> bool:
    """Whether an upload's name has one of the accepted video extensions (the content is checked by probing)."""
    return Path(filename).suffix.lower() in EXTENSIONS


class VideoError(DomainError, ValueError):
    """A video that cannot be used; the message names the file and says why."""


@dataclass(frozen=True)
class VideoInfo:
    path: str
    container: str  # demuxer name, e.g. "mov,mp4,m4a,3gp,3g2,mj2"
    codec: str  # e.g. "h264", "hevc", "mpeg4"
    width: int
    height: int
    fps: float
    frame_count: int
    duration_s: float  # frame_count / fps
    frame_count_source: str  # "metadata", "packets" or "decoded"

    def to_dict(self) -> dict:
        return asdict(self)


def _rate(stream) -> Fraction | None:
    for r in (stream.average_rate, stream.guessed_rate, stream.base_rate):
        if r is not None and r > 0:
            return Fraction(r)
    return None


def _count_packets(container, stream) -> int:
    n = 0
    try:
        for pkt in container.demux(stream):
            if pkt.size:
                n += 1
    except av.error.FFmpegError:
        pass  # a damaged tail: count what could be read
    return n


def _count_decoded(path: Path, max_pixels: int | None) -> tuple[int, str | None]:
    """Frames that decode from the start until the end or the first error (and that error); each frame's size is
    checked (:class:`FrameSizes`)."""
    n, sizes = 0, FrameSizes(path.name, max_pixels)
    try:
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            s.thread_type = "AUTO"
            for frame in c.decode(s):
                sizes.check(n, frame)
                n += 1
    except av.error.FFmpegError as e:
        return n, str(e)
    return n, None


def _check_pixels(name: str, width: int | None, height: int | None, max_pixels: int | None) -> None:
    if max_pixels is not None and width and height and width * height > max_pixels:
        raise VideoError(f"{name}: frames of {width}x{height} have {width * height:,} pixels, over the limit of "
                         f"{max_pixels:,}")


class FrameSizes:
    """Checks each decoded frame of a stream, before it is converted or kept: within ``max_pixels`` and of the
    first frame's size (a stream whose frame size changes is refused: the header and frame 0 may be small and
    later frames huge)."""

    def __init__(self, name: str, max_pixels: int | None):
        self.name, self.max_pixels, self.size = name, max_pixels, None

    def check(self, index: int, frame) -> None:
        size = (frame.width, frame.height)
        _check_pixels(f"{self.name}: frame {index}", *size, self.max_pixels)
        if self.size is None:
            self.size = size
        elif size != self.size:
            raise VideoError(f"{self.name}: frame {index} is {size[0]}x{size[1]}, the frames before it "
                             f"{self.size[0]}x{self.size[1]}: a video whose frame size changes is refused")


def probe_video(path: str | Path, max_duration_s: float | None = None, allow_truncated: bool = False,
                max_pixels: int | None = None) -> VideoInfo:
    """Probe ``path``; raise :class:`VideoError` when it is not a usable video.

    ``max_pixels``: refuse frames larger than this many pixels, from the stream header before any frame is
    decoded, then from each frame this decodes (like images, :data:`app.imaging.DEFAULT_MAX_PIXELS` by default in
    the server); :func:`app.video.sampling.iter_frames` checks every frame it decodes later the same way.

    ``allow_truncated``: accept a file whose container claims more frames than it holds, counting only the
    frames that decode (by default such a file is refused as truncated).
    """
    path = Path(path)
    name = path.name
    if not path.is_file():
        raise VideoError(f"{name}: file not found")
    if path.stat().st_size == 0:
        raise VideoError(f"{name}: the file is empty")
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as e:
        raise VideoError(f"{name}: not a readable video ({e.strerror or e})") from None
    with container:
        if not container.streams.video:
            raise VideoError(f"{name}: the file has no video stream")
        stream = container.streams.video[0]
        codec = stream.codec_context.name
        width, height = stream.codec_context.width, stream.codec_context.height
        _check_pixels(name, width, height, max_pixels)
        rate = _rate(stream)
        try:
            first = next(container.decode(stream), None)
        except av.error.FFmpegError as e:
            raise VideoError(f"{name}: the first frame cannot be decoded ({codec}: {e.strerror or e})") from None
        if first is None:
            raise VideoError(f"{name}: the video stream has no decodable frames")
        width, height = width or first.width, height or first.height
        if not width or not height:
            raise VideoError(f"{name}: the video has no frame size")
        _check_pixels(name, width, height, max_pixels)
        if rate is None:
            raise VideoError(f"{name}: the video has no frame rate")
        claimed = int(stream.frames or 0)
        container.seek(0)
        packets = _count_packets(container, stream)
    if claimed and packets == claimed:
        count, source = claimed, "metadata"
    elif not claimed and packets:
        count, source = packets, "packets"
    else:
        count, err = _count_decoded(path, max_pixels)
        source = "decoded"
        if claimed and count < claimed and not allow_truncated:
            why = f"; decoding stopped with: {err}" if err else ""
            raise VideoError(
                f"{name}: the container claims {claimed} frames but only {count} can be decoded "
                f"(the file looks truncated{why})"
            )
    if count == 0:
        raise VideoError(f"{name}: the video has no frames")
    fps = float(rate)
    duration = count / fps
    if max_duration_s is not None and duration > max_duration_s:
        raise VideoError(f"{name}: the video lasts {duration:.1f} s, longer than the {max_duration_s:g} s allowed")
    return VideoInfo(str(path), container.format.name, codec, int(width), int(height), fps, count, duration, source)
