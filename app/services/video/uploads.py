"""A video upload: probe it, store the file and its poster, add its Media row and a queued analysis run.

Its poster (frame 0) is stored as the preview pyramid, so the gallery shows a video like an image.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import closing
from pathlib import Path

from sqlalchemy.orm import Session

from app import models
from app.config import Settings
from app.maps.previews import make_previews
from app.schemas import VideoOptions
from app.services.video.runs import check_options, enqueue
from app.storage import Storage
from app.video.probe import VideoError, probe_video
from app.video.sampling import iter_frames
from app.vocabulary import MediaKind

MIMES = {".mp4": "video/mp4", ".m4v": "video/mp4", ".mov": "video/quicktime", ".avi": "video/x-msvideo",
         ".mkv": "video/x-matroska", ".webm": "video/webm"}


def store_upload(session: Session, storage: Storage, settings: Settings, flight: models.Flight, filename: str,
                 data: bytes, options: VideoOptions | None = None, actor: str | None = None) -> models.Media:
    """Probe ``data`` (raises :class:`VideoError` naming the problem; nothing is stored then), store the file
    and its poster, add the Media row and a queued analysis run (not committed: the upload commits)."""

    ext = Path(filename).suffix.lower()
    if len(data) > settings.max_upload_bytes:
        raise VideoError(f"{filename}: larger than the upload limit of {settings.max_upload_bytes / 1e6:.1f} MB")
    if not data:
        raise VideoError(f"{filename}: the file is empty")
    tmp_dir = storage.root / "tmp"
    tmp_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=tmp_dir, prefix=".upload-", suffix=ext)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        try:
            info = probe_video(tmp, settings.max_video_seconds, max_pixels=settings.max_pixels)
            with closing(iter_frames(tmp, [0], max_pixels=settings.max_pixels)) as it:
                _, _, poster = next(it)
        except VideoError as exc:  # messages name the temp file: name the upload instead
            raise VideoError(str(exc).replace(Path(tmp).name, filename)) from None
        except StopIteration:
            raise VideoError(f"{filename}: the first frame cannot be decoded") from None
        options = options or VideoOptions()
        check_options(info, options, filename)
        sha = storage.put("video", data, ext=ext)
    finally:
        Path(tmp).unlink(missing_ok=True)
    mime = MIMES.get(ext, "video/mp4")
    probe = {k: v for k, v in info.to_dict().items() if k != "path"} | {"ext": ext}
    media = models.Media(
        flight=flight, kind=MediaKind.VIDEO, filename=filename, mime=mime, width=info.width, height=info.height,
        size_bytes=len(data), sha256=sha, preview_sizes=make_previews(storage, sha, poster, mime), video=probe,
    )
    session.add(media)
    session.flush()
    enqueue(session, storage, media, options, actor=actor, commit=False)
    return media
