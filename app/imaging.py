"""Decoding and validating input images and id labels (uploads and CLI files alike).

Every failure raises :class:`ImageError` with a one-line message that names the file, before any
full decode when possible: the format and pixel count are read from the header first, so a
decompression bomb is refused without being decoded.
"""

from __future__ import annotations

import io
from datetime import datetime
from pathlib import Path

import numpy as np
from PIL import ExifTags, Image, ImageFile, ImageOps, UnidentifiedImageError

from app.errors import DomainError
from app.risk.taxonomy import IGNORE_INDEX, NUM_CLASSES

FORMATS = {"JPEG": "image/jpeg", "MPO": "image/jpeg", "PNG": "image/png", "TIFF": "image/tiff"}
DEFAULT_MAX_PIXELS = 64_000_000  # a little over 6000x4000 x 2: SDD originals pass, bombs do not
MAX_JPEG_SCANS = 100
"""The most scans (SOS markers) a JPEG may have: encoders write 1 (baseline) to about 10 (progressive); a
progressive "scan bomb" of thousands makes each full decode take a minute, and every view decodes again."""

Image.MAX_IMAGE_PIXELS = None  # we check the pixel count ourselves, with a clear message


class ImageError(DomainError, ValueError):
    """An input that is not a usable image or label; the message names the file and the problem."""


def _open(data: bytes, name: str, max_pixels: int) -> Image.Image:
    if not data:
        raise ImageError(f"{name}: empty file")
    try:
        img = Image.open(io.BytesIO(data))
    except UnidentifiedImageError as exc:
        raise ImageError(f"{name}: not an image (JPEG, PNG or TIFF expected)") from exc
    except Exception as exc:  # PIL raises many types on hostile headers
        raise ImageError(f"{name}: unreadable image header ({exc})") from exc
    if img.format not in FORMATS:
        raise ImageError(f"{name}: unsupported format {img.format} (JPEG, PNG or TIFF expected)")
    w, h = img.size
    if w < 1 or h < 1:
        raise ImageError(f"{name}: image has no pixels")
    if w * h > max_pixels:
        raise ImageError(f"{name}: {w}x{h} is {w * h / 1e6:.1f} Mpx, over the limit of {max_pixels / 1e6:.1f} Mpx")
    if img.format in ("JPEG", "MPO") and (scans := data.count(b"\xff\xda")) > MAX_JPEG_SCANS:
        # 0xFFDA starts a scan: entropy-coded data stuffs every 0xFF with 0x00, so it occurs nowhere else (an
        # EXIF thumbnail's scans count too: a few more, never a hundred)
        raise ImageError(f"{name}: a JPEG of {scans} scans (at most {MAX_JPEG_SCANS}): each decode would take "
                         "minutes")
    return img


def _load(img: Image.Image, name: str) -> None:
    # strict decoding is our policy; WeasyPrint sets this process-wide flag to True when it is imported
    ImageFile.LOAD_TRUNCATED_IMAGES = False
    try:
        img.load()
    except Exception as exc:
        raise ImageError(f"{name}: corrupt or truncated image data ({exc})") from exc


def decode_image(data: bytes, name: str = "image", max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """JPEG/PNG/TIFF bytes -> (H, W, 3) uint8 RGB, EXIF orientation applied."""
    img = _open(data, name, max_pixels)
    _load(img, name)
    try:
        ImageOps.exif_transpose(img, in_place=True)  # in place: no copy of an upright image
    except Exception:  # a broken orientation tag is not worth refusing the image for
        pass
    return np.asarray(img if img.mode == "RGB" else img.convert("RGB"))


def check_jpeg_data(data: bytes, name: str = "image") -> None:
    """Refuse a JPEG whose scans end before its last row (:class:`ImageError`). Pillow decodes such a file (a
    header claiming more pixels than the data holds, closed by an early EOI marker) and fills the rest with
    grey; FFmpeg's decoder, told to treat every error as fatal, does not. A second decode, done once, at
    upload; other formats pass."""
    if not data.startswith(b"\xff\xd8"):
        return
    import av  # the video dependency; loaded only here

    codec = av.CodecContext.create("mjpeg", "r")
    codec.options = {"err_detect": "explode"}
    try:
        frames = codec.decode(av.Packet(data))
    except av.error.FFmpegError as exc:
        raise ImageError(f"{name}: the JPEG's data is incomplete or corrupt ({exc.strerror or exc})") from None
    if not frames:
        raise ImageError(f"{name}: the JPEG's data is incomplete (no full picture)")


def single_pass(data: bytes) -> bool:
    """Whether decoding ``data`` (an image :func:`decode_image` accepts) is one pass over its pixels: a baseline
    JPEG or a PNG; not a progressive JPEG (a pass per scan, up to :data:`MAX_JPEG_SCANS`) or a TIFF (any
    compression, strips or tiles)."""
    img = Image.open(io.BytesIO(data))
    return img.format == "PNG" or (img.format in ("JPEG", "MPO") and not img.info.get("progressive"))


def read_image(path: str | Path, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    return decode_image(data, str(path), max_pixels)


def image_format(data: bytes, name: str = "image", max_pixels: int = DEFAULT_MAX_PIXELS) -> tuple[str, int, int]:
    """(MIME type, width, height) from the header alone."""
    img = _open(data, name, max_pixels)
    return FORMATS[img.format], img.size[0], img.size[1]


def read_label(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """An 8-bit id PNG -> (H, W) uint8; refuses colour labels, wrong sizes and unknown ids."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    img = _open(data, str(path), DEFAULT_MAX_PIXELS)
    _load(img, str(path))
    if img.mode not in ("L", "P"):
        raise ImageError(f"{path}: label must be a single-channel 8-bit id image, got mode {img.mode}")
    lab = np.asarray(img, dtype=np.uint8)  # a palette PNG's indices are the ids
    if shape is not None and lab.shape != tuple(shape):
        raise ImageError(f"{path}: label is {lab.shape[1]}x{lab.shape[0]}, image is {shape[1]}x{shape[0]}")
    bad = np.unique(lab[(lab >= NUM_CLASSES) & (lab != IGNORE_INDEX)])
    if bad.size:
        raise ImageError(f"{path}: unknown class ids {', '.join(map(str, bad[:5]))} (valid 0..{NUM_CLASSES - 1}, 255)")
    return lab


_EXIF_TAGS = {v: k for k, v in ExifTags.TAGS.items()}


def read_exif(data: bytes) -> dict:
    """Altitude (m), camera, focal length (mm), capture time from EXIF where present; {} otherwise."""
    try:
        img = Image.open(io.BytesIO(data))
        exif = img.getexif()
    except Exception:
        return {}
    out: dict = {}
    ifd = exif.get_ifd(ExifTags.IFD.Exif) if exif else {}
    make, model = exif.get(_EXIF_TAGS["Make"]), exif.get(_EXIF_TAGS["Model"])
    if make or model:
        out["camera"] = " ".join(str(s).strip("\x00 ") for s in (make, model) if s)
    focal = ifd.get(_EXIF_TAGS["FocalLength"])
    if focal:
        out["focal_length_mm"] = float(focal)
    when = ifd.get(_EXIF_TAGS["DateTimeOriginal"]) or exif.get(_EXIF_TAGS["DateTime"])
    if when:
        try:
            out["taken_at"] = datetime.strptime(str(when).strip("\x00"), "%Y:%m:%d %H:%M:%S").isoformat()
        except ValueError:
            pass
    gps = exif.get_ifd(ExifTags.IFD.GPSInfo) if exif else {}
    if gps and 6 in gps:  # GPSAltitude; GPSAltitudeRef 1 = below sea level
        alt = float(gps[6])
        ref = gps.get(5)  # a BYTE tag: Pillow returns b"\x01"
        ref = ref[0] if isinstance(ref, bytes) and ref else ref
        out["altitude_m"] = -alt if ref == 1 else alt
    return out
