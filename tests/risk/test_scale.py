import math

import pytest

from app.risk.scale import GroundScale, format_distance, ground_scale, scale_from_metadata, to_metres, to_pixels


def test_ground_scale_formula():
    s = ground_scale(30, 8.8, 13.2, 6000)
    assert s.metres_per_pixel == pytest.approx(0.0075)
    assert s.source == "camera"
    assert s.label() == "0.75 cm/px (camera)"
    assert ground_scale(60, 8.8, 13.2, 6000).metres_per_pixel == pytest.approx(0.015)  # linear in altitude


@pytest.mark.parametrize("arg", ["altitude_m", "focal_length_mm", "sensor_width_mm", "image_width_px"])
@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), True, "ten", None])
def test_ground_scale_rejects_bad_values(arg, bad):
    kw = {"altitude_m": 30, "focal_length_mm": 8.8, "sensor_width_mm": 13.2, "image_width_px": 6000, arg: bad}
    with pytest.raises(ValueError, match=arg):
        ground_scale(**kw)


def test_groundscale_validates_and_converts():
    with pytest.raises(ValueError, match="metres_per_pixel"):
        GroundScale(0.0)
    with pytest.raises(ValueError, match="source"):
        GroundScale(0.01, "")
    s = GroundScale(0.0075, "exif")
    assert to_pixels(3.0, s) == pytest.approx(400)
    assert to_metres(400, s) == pytest.approx(3.0)
    assert to_metres(400, None) is None
    with pytest.raises(ValueError, match="non-negative"):
        to_pixels(-1, s)
    assert s.to_dict() == {"metres_per_pixel": 0.0075, "source": "exif", "label": "0.75 cm/px (exif)"}


def test_scale_from_metadata_sources():
    exif = {"altitude_m": 30.0, "focal_length_mm": 8.8, "camera": "DJI FC6310"}
    assert scale_from_metadata(exif, image_width_px=6000) is None  # no sensor width
    s = scale_from_metadata(exif, {"sensor_width_mm": 13.2}, image_width_px=6000)
    assert s.metres_per_pixel == pytest.approx(0.0075) and s.source == "flight+exif"
    # a per-flight height above ground overrides the EXIF (sea-level) GPS altitude
    s = scale_from_metadata(exif, {"altitude_agl_m": 60, "sensor_width_mm": 13.2}, image_width_px=6000)
    assert s.metres_per_pixel == pytest.approx(0.015)
    s = scale_from_metadata({}, {"metres_per_pixel": 0.02})
    assert s == GroundScale(0.02, "flight")
    full = {"altitude_m": 30, "focal_length_mm": 8.8, "sensor_width_mm": 13.2, "image_width_px": 6000}
    assert scale_from_metadata(full).source == "exif"
    # portrait (rotated) image: the long side goes with the sensor width
    s = scale_from_metadata(full, image_width_px=4000, image_height_px=6000)
    assert s.metres_per_pixel == pytest.approx(0.0075)
    # 35 mm equivalent: 36 * 8.8 / 24 = 13.2 mm
    s = scale_from_metadata({"altitude_m": 30, "focal_length_mm": 8.8, "focal_length_35mm": 24}, image_width_px=6000)
    assert s.metres_per_pixel == pytest.approx(0.0075)


def test_scale_from_metadata_bad_values():
    assert scale_from_metadata(None) is None
    bad = {"altitude_m": -5, "focal_length_mm": 8.8, "sensor_width_mm": 13.2, "image_width_px": 6000}
    assert scale_from_metadata(bad) is None
    with pytest.raises(ValueError, match="altitude_m"):
        scale_from_metadata(bad, strict=True)
    with pytest.raises(ValueError, match="missing sensor_width_mm"):
        scale_from_metadata({"altitude_m": 30, "focal_length_mm": 8.8}, image_width_px=6000, strict=True)
    assert scale_from_metadata({"metres_per_pixel": "x"}) is None


def test_format_distance_always_shows_scale():
    assert format_distance(123.4, None) == "123 px (no ground scale)"
    text = format_distance(400, GroundScale(0.0075, "exif"))
    assert text == "400 px = 3 m @ 0.75 cm/px (exif)"
    assert math.isclose(GroundScale(0.0075).to_pixels(0.15), 20)
