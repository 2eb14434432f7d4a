"""Video in, risk video out: probing, frame sampling, temporal risk memory, annotated H.264 output.

The engine half of video support; :func:`app.video.pipeline.process_video` is the entry point a background
job calls (progress callback, cancel flag, resume). PyAV (``av``) is required.
"""

from app.video.probe import VideoError, VideoInfo, probe_video

__all__ = ["VideoError", "VideoInfo", "probe_video"]
