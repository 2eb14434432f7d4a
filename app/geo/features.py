"""Geographic outputs: GeoJSON FeatureCollections (RFC 7946: EPSG:4326, longitude first) of footprints and
landing zones, and the same collection as KML for Google Earth and DJI Pilot (footprints filled in the colour
of their highest risk level, zones as point placemarks).

A footprint feature has ``kind: "footprint"`` and ``max_level`` (None: not predicted yet); a zone feature
``kind: "landing_zone"`` with ``radius_m`` and its ``reasons``.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

from app.risk.taxonomy import LEVELS

KML_NS = "http://www.opengis.net/kml/2.2"
UNKNOWN_STYLE = "level-unknown"
FILL_ALPHA = "80"


def footprint_feature(polygon: dict, properties: dict) -> dict:
    return {"type": "Feature", "geometry": polygon, "properties": {"kind": "footprint", **properties}}


def zone_feature(lon: float, lat: float, zone: dict, rank: int, properties: dict | None = None) -> dict:
    """A landing zone (:meth:`app.risk.zones.Zone.to_dict`) at (lon, lat) as a Point feature, ``rank`` 1 = best."""
    props = {"kind": "landing_zone", "rank": rank, "radius_m": zone.get("radius_m"),
             "radius_px": zone.get("radius_px"), "score": zone.get("score"), "reasons": zone.get("reasons", [])}
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [round(float(lon), 8),
                                                                            round(float(lat), 8)]},
            "properties": props | (properties or {})}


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


def _style(doc: ET.Element, sid: str, rgb) -> None:
    style = _sub(doc, "Style", id=sid)
    _sub(_sub(style, "LineStyle"), "color", _kml_color(rgb, "ff"))
    _sub(_sub(style, "PolyStyle"), "color", _kml_color(rgb, FILL_ALPHA))


def _description(props: dict) -> str:
    return "\n".join(f"{k}: {json.dumps(v) if isinstance(v, (dict, list)) else v}" for k, v in props.items()
                     if k not in ("kind",) and v is not None)


def _coords(ring) -> str:
    return " ".join(f"{x},{y}" for x, y in ring)


def to_kml(fc: dict) -> bytes:
    """The collection as a KML 2.2 document (Polygon and Point features; other geometries are left out)."""
    ET.register_namespace("", KML_NS)
    root = ET.Element(f"{{{KML_NS}}}kml")
    doc = _sub(root, "Document")
    _sub(doc, "name", fc.get("name", "groundrisk"))
    for lv in LEVELS:
        _style(doc, f"level-{lv.level}", lv.color)
    _style(doc, UNKNOWN_STYLE, (128, 128, 128))
    for feature in fc["features"]:
        geom, props = feature["geometry"], feature.get("properties", {})
        mark = _sub(doc, "Placemark")
        if geom["type"] == "Polygon":
            level = props.get("max_level")
            _sub(mark, "name", str(props.get("name", "footprint")))
            _sub(mark, "description", _description(props))
            _sub(mark, "styleUrl", f"#level-{level}" if level is not None else f"#{UNKNOWN_STYLE}")
            poly = _sub(mark, "Polygon")
            _sub(poly, "tessellate", "1")
            _sub(_sub(_sub(poly, "outerBoundaryIs"), "LinearRing"), "coordinates", _coords(geom["coordinates"][0]))
        elif geom["type"] == "Point":
            label = f"zone {props.get('rank', '')}".strip()
            if props.get("radius_m") is not None:
                label += f" (r {props['radius_m']:g} m)"
            _sub(mark, "name", str(props.get("name", label)))
            _sub(mark, "description", _description(props))
            _sub(_sub(mark, "Point"), "coordinates", _coords([geom["coordinates"]]))
        else:
            doc.remove(mark)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)
