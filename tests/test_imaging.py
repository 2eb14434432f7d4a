"""Decoding and validating input images and id labels: refusals with messages, EXIF, labels."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from app.imaging import (
    DEFAULT_MAX_PIXELS,
    ImageError,
    decode_image,
    image_format,
    read_exif,
    read_image,
    read_label,
)


def _encode(img: Image.Image, fmt: str, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, fmt, **kw)
    return buf.getvalue()


def _gradient(w: int = 64, h: int = 48) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x * 4 % 256, y * 5 % 256, (x + y) * 2 % 256], axis=2).astype(np.uint8)


@pytest.fixture(scope="module")
def huge_png() -> bytes:
    # 20000 x 20000 = 400 Mpx of 1-bit zeros: under 50 kB compressed, 400 MB if decoded to RGB
    return _encode(Image.new("1", (20000, 20000)), "PNG")


# --------------------------------------------------------------------------------------------- decode


def test_png_decodes_exactly():
    arr = _gradient()
    out = decode_image(_encode(Image.fromarray(arr), "PNG"))
    assert out.shape == (48, 64, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, arr)


def test_rgba_and_grey_become_rgb():
    arr = _gradient(10, 6)
    rgba = np.dstack([arr, np.full((6, 10), 128, np.uint8)])
    np.testing.assert_array_equal(decode_image(_encode(Image.fromarray(rgba), "PNG")), arr)
    grey = arr[:, :, 0]
    out = decode_image(_encode(Image.fromarray(grey), "PNG"))
    assert out.shape == (6, 10, 3)
    np.testing.assert_array_equal(out, np.repeat(grey[:, :, None], 3, axis=2))


def test_jpeg_and_tiff_decode():
    arr = _gradient()
    jpg = decode_image(_encode(Image.fromarray(arr), "JPEG", quality=95))
    assert jpg.shape == arr.shape
    assert np.abs(jpg.astype(int) - arr).mean() < 4
    np.testing.assert_array_equal(decode_image(_encode(Image.fromarray(arr), "TIFF")), arr)


def test_exif_orientation_applied():
    # orientation 6 = "rotate 90 CW to display": a 40x20 (w x h) file is shown as 20x40
    arr = np.zeros((20, 40, 3), np.uint8)
    arr[:, :20] = (255, 0, 0)  # left half red
    exif = Image.Exif()
    exif[0x0112] = 6
    out = decode_image(_encode(Image.fromarray(arr), "PNG", exif=exif))
    assert out.shape == (40, 20, 3)
    # after a clockwise turn the file's left half is on top
    assert tuple(out[5, 10]) == (255, 0, 0) and tuple(out[35, 10]) == (0, 0, 0)


def test_zero_bytes():
    with pytest.raises(ImageError, match="upload.jpg: empty file"):
        decode_image(b"", "upload.jpg")


def test_text_bytes():
    with pytest.raises(ImageError, match=r"notes.txt: not an image \(JPEG, PNG or TIFF expected\)"):
        decode_image(b"hello, this is not an image\n" * 10, "notes.txt")


def test_truncated_jpeg():
    data = _encode(Image.fromarray(_gradient(256, 192)), "JPEG", quality=90)
    with pytest.raises(ImageError, match="half.jpg: corrupt or truncated image data"):
        decode_image(data[: len(data) // 2], "half.jpg")


def test_truncated_png():
    rng = np.random.default_rng(0)
    data = _encode(Image.fromarray(rng.integers(0, 256, (128, 128, 3)).astype(np.uint8)), "PNG")
    with pytest.raises(ImageError, match="cut.png: corrupt or truncated image data"):
        decode_image(data[: len(data) // 2], "cut.png")


def test_png_header_only():
    data = _encode(Image.fromarray(_gradient()), "PNG")
    with pytest.raises(ImageError, match="head.png"):
        decode_image(data[:40], "head.png")  # signature + IHDR, no image data


def test_huge_png_refused_from_header(huge_png):
    # 20000 * 20000 = 400_000_000 px = 400.0 Mpx > 64.0 Mpx
    with pytest.raises(ImageError) as ei:
        decode_image(huge_png, "bomb.png")
    msg = str(ei.value)
    assert msg.startswith("bomb.png: ")
    assert "20000x20000 is 400.0 Mpx, over the limit of 64.0 Mpx" in msg
    # the refusal comes from the header alone: the same file cut to its first 100 bytes (no pixel data at all)
    # is refused for its size, not as truncated
    with pytest.raises(ImageError, match="20000x20000 is 400.0 Mpx, over the limit"):
        decode_image(huge_png[:100], "bomb.png")
    # the header check also guards image_format
    with pytest.raises(ImageError, match="over the limit"):
        image_format(huge_png, "bomb.png")


def test_max_pixels_is_inclusive_limit():
    data = _encode(Image.fromarray(_gradient(10, 10)), "PNG")
    assert decode_image(data, max_pixels=100).shape == (10, 10, 3)  # 100 px == limit: accepted
    with pytest.raises(ImageError, match=r"10x10 is 0.0 Mpx, over the limit of 0.0 Mpx"):
        decode_image(data, max_pixels=99)


def test_default_limit_admits_sdd_originals():
    assert 6000 * 4000 <= DEFAULT_MAX_PIXELS < 20000 * 20000


@pytest.mark.parametrize("fmt", ["GIF", "BMP"])
def test_unsupported_formats(fmt):
    data = _encode(Image.fromarray(_gradient(8, 8)), fmt)
    with pytest.raises(ImageError, match=rf"x.{fmt.lower()}: unsupported format {fmt} \(JPEG, PNG or TIFF expected\)"):
        decode_image(data, f"x.{fmt.lower()}")


def test_image_format_from_header():
    arr = _gradient(33, 17)
    assert image_format(_encode(Image.fromarray(arr), "PNG")) == ("image/png", 33, 17)
    assert image_format(_encode(Image.fromarray(arr), "JPEG")) == ("image/jpeg", 33, 17)
    assert image_format(_encode(Image.fromarray(arr), "TIFF")) == ("image/tiff", 33, 17)


def test_read_image_file_and_missing(tmp_path):
    arr = _gradient()
    p = tmp_path / "a.png"
    Image.fromarray(arr).save(p)
    np.testing.assert_array_equal(read_image(p), arr)
    missing = tmp_path / "missing.png"
    with pytest.raises(ImageError, match=r"missing.png: cannot read"):
        read_image(missing)


def test_read_image_names_path_in_errors(tmp_path):
    p = tmp_path / "broken.jpg"
    p.write_bytes(b"\xff\xd8\xff\xe0garbage")
    with pytest.raises(ImageError) as ei:
        read_image(p)
    assert str(p) in str(ei.value)


def test_image_error_is_value_error():
    assert issubclass(ImageError, ValueError)


# --------------------------------------------------------------------------------------------- exif


def _exif_jpeg(**gps) -> bytes:
    exif = Image.Exif()
    exif[0x010F] = "DJI"  # Make
    exif[0x0110] = "FC6310"  # Model
    sub = exif.get_ifd(0x8769)  # Exif IFD
    sub[0x9003] = "2019:06:01 12:34:56"  # DateTimeOriginal
    sub[0x920A] = 8.8  # FocalLength
    if gps:
        g = exif.get_ifd(0x8825)
        for k, v in gps.items():
            g[{"ref": 5, "alt": 6}[k]] = v
    return _encode(Image.new("RGB", (16, 16)), "JPEG", exif=exif)


def test_read_exif_camera_time_focal():
    info = read_exif(_exif_jpeg())
    assert info["camera"] == "DJI FC6310"
    assert info["taken_at"] == "2019-06-01T12:34:56"
    assert info["focal_length_mm"] == pytest.approx(8.8)
    assert "altitude_m" not in info


def test_read_exif_altitude_above_sea_level():
    info = read_exif(_exif_jpeg(ref=0, alt=52.5))
    assert info["altitude_m"] == pytest.approx(52.5)


def test_read_exif_altitude_below_sea_level():
    # GPSAltitudeRef = 1 means below sea level: the altitude is negative.
    # (GPSAltitudeRef is an EXIF BYTE tag; Pillow writes it as BYTE and reads it back as b'\x01'.)
    info = read_exif(_exif_jpeg(ref=1, alt=12.0))
    assert info["altitude_m"] == pytest.approx(-12.0)


def test_read_exif_datetime_fallback_and_bad_date():
    exif = Image.Exif()
    exif[0x0132] = "2020:01:02 03:04:05"  # DateTime (IFD0), no DateTimeOriginal
    info = read_exif(_encode(Image.new("RGB", (8, 8)), "JPEG", exif=exif))
    assert info == {"taken_at": "2020-01-02T03:04:05"}
    exif = Image.Exif()
    exif[0x0132] = "yesterday"
    assert read_exif(_encode(Image.new("RGB", (8, 8)), "JPEG", exif=exif)) == {}


def test_read_exif_none_or_garbage():
    assert read_exif(_encode(Image.new("RGB", (8, 8)), "PNG")) == {}
    assert read_exif(b"") == {}
    assert read_exif(b"not an image at all") == {}


# --------------------------------------------------------------------------------------------- labels


def test_read_label_grey_and_palette(tmp_path):
    lab = np.random.default_rng(1).integers(0, 24, (12, 20)).astype(np.uint8)
    lab[0, :3] = 255
    p = tmp_path / "l.png"
    Image.fromarray(lab).save(p)
    out = read_label(p, shape=(12, 20))
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out, lab)
    # a palette PNG's indices are the ids
    pal = Image.fromarray(lab).convert("L")
    pimg = Image.frombytes("P", pal.size, pal.tobytes())
    pimg.putpalette([v for i in range(256) for v in (i, 255 - i, 0)])
    pp = tmp_path / "p.png"
    pimg.save(pp)
    np.testing.assert_array_equal(read_label(pp), lab)


def test_read_label_refuses_rgb(tmp_path):
    p = tmp_path / "colour_label.png"
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(p)
    with pytest.raises(ImageError) as ei:
        read_label(p)
    assert str(p) in str(ei.value)
    assert "single-channel 8-bit id image, got mode RGB" in str(ei.value)


def test_read_label_refuses_16_bit(tmp_path):
    p = tmp_path / "deep.png"
    Image.fromarray(np.zeros((4, 4), np.uint16)).save(p)
    with pytest.raises(ImageError, match="got mode I"):
        read_label(p)


def test_read_label_wrong_size(tmp_path):
    p = tmp_path / "small.png"
    Image.fromarray(np.zeros((10, 15), np.uint8)).save(p)  # 15 wide, 10 high
    with pytest.raises(ImageError) as ei:
        read_label(p, shape=(20, 30))
    assert str(ei.value) == f"{p}: label is 15x10, image is 30x20"


def test_read_label_unknown_ids(tmp_path):
    lab = np.zeros((5, 5), np.uint8)
    lab[0, 0], lab[1, 1], lab[2, 2] = 30, 24, 255  # 255 is ignore (allowed); 24 and 30 are not classes
    p = tmp_path / "bad_ids.png"
    Image.fromarray(lab).save(p)
    with pytest.raises(ImageError) as ei:
        read_label(p)
    assert str(p) in str(ei.value)
    assert "unknown class ids 24, 30 (valid 0..23, 255)" in str(ei.value)


def test_read_label_missing_and_not_png(tmp_path):
    with pytest.raises(ImageError, match="nolabel.png: cannot read"):
        read_label(tmp_path / "nolabel.png")
    p = tmp_path / "text.png"
    p.write_text("label?")
    with pytest.raises(ImageError, match="text.png: not an image"):
        read_label(p)


def test_truncated_jpeg_is_refused_even_after_weasyprint_import():
    # WeasyPrint flips PIL's global LOAD_TRUNCATED_IMAGES on import; our decoding must stay strict
    import io

    from PIL import Image, ImageFile

    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (256, 256, 3), dtype=np.uint8)).save(buf, "JPEG")
    ImageFile.LOAD_TRUNCATED_IMAGES = True
    with pytest.raises(ImageError, match="half.jpg: corrupt or truncated"):
        decode_image(buf.getvalue()[: len(buf.getvalue()) * 2 // 3], "half.jpg")


def test_a_jpeg_scan_bomb_is_refused_from_its_markers():
    """Issue 35 (6): a progressive JPEG's scans are counted before any decode; an ordinary one (10) passes."""
    from app.imaging import MAX_JPEG_SCANS, image_format

    progressive = _encode(Image.fromarray(_gradient()), "JPEG", progressive=True)
    assert decode_image(progressive).shape == (48, 64, 3)
    last_scan = progressive[progressive.rindex(b"\xff\xda"):-2]  # the final scan, repeated as a bomb would
    bomb = progressive[:-2] + last_scan * MAX_JPEG_SCANS + b"\xff\xd9"
    with pytest.raises(ImageError, match=r"a JPEG of 1\d\d scans \(at most 100\)"):
        image_format(bomb, "bomb.jpg")


def test_a_jpeg_whose_data_ends_early_is_refused():
    """Issue 35 LOW: a JPEG cut short and closed with an EOI marker decodes in Pillow (grey below the cut); the
    upload's check refuses it, and passes whole baseline, progressive and EXIF-carrying JPEGs."""
    from app.imaging import check_jpeg_data

    rgb = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    whole = _encode(Image.fromarray(rgb), "JPEG", quality=80)
    exif = Image.Exif()
    exif[0x0112] = 6
    for ok in (whole, _encode(Image.fromarray(rgb), "JPEG", progressive=True),
               _encode(Image.fromarray(rgb), "JPEG", exif=exif)):
        check_jpeg_data(ok, "ok.jpg")
    cut = whole[:len(whole) // 3] + b"\xff\xd9"
    assert decode_image(cut).shape == (120, 160, 3)  # what Pillow alone accepts
    with pytest.raises(ImageError, match="cut.jpg: the JPEG's data is incomplete"):
        check_jpeg_data(cut, "cut.jpg")
    check_jpeg_data(_encode(Image.fromarray(rgb), "PNG"), "x.png")  # not a JPEG: not this check's
