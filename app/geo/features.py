"""Geographic outputs: GeoJSON FeatureCollections (RFC 7946: EPSG:4326, longitude first) of footprints,
landing zones and probable people and vehicles, and the same collection as KML for Google Earth and DJI Pilot
(footprints filled in the colour of their highest risk level, zones and objects as point placemarks).

A footprint feature has ``kind: "footprint"`` and ``max_level`` (None: not predicted yet); a zone feature
``kind: "landing_zone"`` with ``radius_m`` and its ``reasons``; a probable object (:mod:`app.geo.objects`)
``kind: "probable_object"`` with its class, level, areas and expected count; an ``operational_volume`` is drawn
as an outline and the part of it ``not_seen`` by the imagery in translucent grey.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

from app.geo.footprint import pixel_to_wgs84
from app.risk.taxonomy import LEVELS

KML_NS = "http://www.opengis.net/kml/2.2"
UNKNOWN_STYLE = "level-unknown"
FILL_ALPHA = "80"
AREA_STYLES = {"operational_volume": ("volume", (20, 60, 220), "00"), "not_seen": ("not-seen", (90, 90, 90), "60")}
"""Polygon kinds other than footprints: (style id, colour, fill alpha)."""


def footprint_feature(polygon: dict, properties: dict) -> dict:
    return {"type": "Feature", "geometry": polygon, "properties": {"kind": "footprint", **properties}}


def zone_feature(lon: float, lat: float, zone: dict, rank: int, properties: dict | None = None) -> dict:
    """A landing zone (:meth:`app.risk.zones.Zone.to_dict`) at (lon, lat) as a Point feature, ``rank`` 1 = best."""
    props = {"kind": "landing_zone", "rank": rank, "radius_m": zone.get("radius_m"),
             "radius_px": zone.get("radius_px"), "score": zone.get("score"), "reasons": zone.get("reasons", [])}
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [round(float(lon), 8),
                                                                            round(float(lat), 8)]},
            "properties": props | (properties or {})}


def photo_zone_features(georef: dict, width: int, height: int, zones: list[dict], name: str,
                        properties: dict | None = None) -> list[dict]:
    """A photo's landing zones (pixels of a ``width`` x ``height`` image) as points placed in its footprint
    (:func:`app.geo.footprint.pixel_to_wgs84`), named ``NAME zone RANK``."""
    if not zones:
        return []
    lons, lats = pixel_to_wgs84(georef, width, height, [z["x"] + 0.5 for z in zones], [z["y"] + 0.5 for z in zones])
    return [zone_feature(lon, lat, z, rank, {**(properties or {}), "name": f"{name} zone {rank}"})
            for rank, (z, lon, lat) in enumerate(zip(zones, lons, lats), 1)]


def object_feature(lon: float, lat: float, obj: dict, name: str, properties: dict | None = None) -> dict:
    """A probable object (:func:`app.geo.objects.probable_objects`) at (lon, lat) as a Point feature."""
    props = {"kind": "probable_object", "name": name, "object": obj["kind"],
             **{k: v for k, v in obj.items() if k != "kind"}}
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [round(float(lon), 8),
                                                                            round(float(lat), 8)]},
            "properties": props | (properties or {})}


def object_features(to_wgs84, objects: list[dict], name: str, properties: dict | None = None) -> list[dict]:
    """Probable objects (their ``x``, ``y``: continuous image pixels) placed by ``to_wgs84(cols, rows)`` ->
    (lons, lats) (a photo's footprint or a raster's transform), named ``NAME person N`` / ``NAME vehicle N``."""
    if not objects:
        return []
    lons, lats = to_wgs84([o["x"] for o in objects], [o["y"] for o in objects])
    return [object_feature(lon, lat, o, f"{name} {o['kind']} {i}", properties)
            for i, (o, lon, lat) in enumerate(zip(objects, lons, lats), 1)]


def collection(name: str, features: list[dict], properties: dict | None = None) -> dict:
    return {"type": "FeatureCollection", "name": name, "properties": properties or {}, "features": features}


def geojson_bytes(fc: dict) -> bytes:
    return (json.dumps(fc, indent=1) + "\n").encode()


def _kml_color(rgb, alpha: str) -> str:
    r, g, b = rgb
    return f"{alpha}{b:02x}{g:02x}{r:02x}"  # KML: aabbggrr


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib) -> ET.Element:
    el = ET.SubElement(parent, f"{{{KML_NS}}}{tag}", attrib)
    if text is not None:
        el.text = text
    return el


def _style(doc: ET.Element, sid: str, rgb, fill: str = FILL_ALPHA) -> None:
    style = _sub(doc, "Style", id=sid)
    _sub(_sub(style, "LineStyle"), "color", _kml_color(rgb, "ff"))
    _sub(_sub(style, "PolyStyle"), "color", _kml_color(rgb, fill))
    _sub(_sub(style, "IconStyle"), "color", _kml_color(rgb, "ff"))


def _description(props: dict) -> str:
    return "\n".join(f"{k}: {json.dumps(v) if isinstance(v, (dict, list)) else v}" for k, v in props.items()
                     if k not in ("kind",) and v is not None)


def _coords(ring) -> str:
    return " ".join(f"{x},{y}" for x, y in ring)


def _polygon(parent: ET.Element, rings) -> None:
    poly = _sub(parent, "Polygon")
    _sub(poly, "tessellate", "1")
    for i, ring in enumerate(rings):
        boundary = _sub(poly, "outerBoundaryIs" if i == 0 else "innerBoundaryIs")
        _sub(_sub(boundary, "LinearRing"), "coordinates", _coords(ring))


def _style_url(props: dict) -> str:
    if props.get("kind") in AREA_STYLES:
        return f"#{AREA_STYLES[props['kind']][0]}"
    level = props.get("level") if props.get("kind") == "probable_object" else props.get("max_level")
    return f"#level-{level}" if level is not None else f"#{UNKNOWN_STYLE}"


def to_kml(fc: dict) -> bytes:
    """The collection as a KML 2.2 document (Polygon, MultiPolygon and Point features; other geometries are left
    out)."""
    ET.register_namespace("", KML_NS)
    root = ET.Element(f"{{{KML_NS}}}kml")
    doc = _sub(root, "Document")
    _sub(doc, "name", fc.get("name", "groundrisk"))
    for lv in LEVELS:
        _style(doc, f"level-{lv.level}", lv.color)
    _style(doc, UNKNOWN_STYLE, (128, 128, 128))
    for sid, rgb, fill in AREA_STYLES.values():
        _style(doc, sid, rgb, fill)
    for feature in fc["features"]:
        geom, props = feature["geometry"], feature.get("properties", {})
        mark = _sub(doc, "Placemark")
        if geom["type"] in ("Polygon", "MultiPolygon"):
            _sub(mark, "name", str(props.get("name", props.get("kind", "area"))))
            _sub(mark, "description", _description(props))
            _sub(mark, "styleUrl", _style_url(props))
            if geom["type"] == "Polygon":
                _polygon(mark, geom["coordinates"])
            else:
                multi = _sub(mark, "MultiGeometry")
                for rings in geom["coordinates"]:
                    _polygon(multi, rings)
        elif geom["type"] == "Point":
            label = f"zone {props.get('rank', '')}".strip()
            if props.get("radius_m") is not None:
                label += f" (r {props['radius_m']:g} m)"
            _sub(mark, "name", str(props.get("name", label)))
            _sub(mark, "description", _description(props))
            if props.get("kind") == "probable_object":
                _sub(mark, "styleUrl", _style_url(props))
            _sub(_sub(mark, "Point"), "coordinates", _coords([geom["coordinates"]]))
        else:
            doc.remove(mark)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)
