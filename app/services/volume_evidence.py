"""The operational volume in a report (issue 37): which share of the flight geography / ground risk buffer the
report's analysed images cover, the people observed inside it, the landing zones inside it, and plainly what
was not seen.

:class:`VolumeEvidence` is fed each chosen media by :func:`app.services.reports.gather` (:meth:`add`, with the
P(person) plane of the map of record it already read, or a certified label's class map) and gives
``report["sora"]["volume"]`` (:meth:`section`). People inside the volume are counted as the report counts them
per image (:mod:`app.risk.density`: the expected count from the calibrated P(person), the person regions of a
certified label) on the cells of each image that lie inside the volume only (:func:`app.geo.volume.pixel_mask`);
an image outside the model's validated domain is "not assessable here". Footprints that overlap count their
shared ground once per image, in the people and in the area alike, so the density is an area-weighted mean of
the images; the expected people on the covered ground is that density times the covered (union) area.
An orthomosaic counts the ground its latest finished run saw (:func:`app.geo.volume.seen_extent`: its risk COG's
known cells, not its bounds) and its landing zones inside; its people inside the volume are not counted (its run
keeps no per-cell probabilities: said in *Not seen*).
No HTTP, no database session: the flight's rows and the gathered report items in, a dict out.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app import models
from app.geo.features import photo_zone_features
from app.geo.volume import contains, coverage, pixel_mask, seen_extent
from app.risk import density
from app.services.geo import media_georef, no_footprint_why
from app.vocabulary import MediaKind

NOT_SEEN = ("nothing is known there from this imagery: no people, vehicles, structures or landing zones were "
            "observed on it, which is not evidence that there are none")
COUNTED = ("people counted on the cells of each analysed image that lie inside the volume, as the report counts "
           "them per image (expected count from the calibrated P(person); person regions of certified labels); "
           "overlapping images count their shared ground once each, in the people and the area alike")
ORTHO_NOT_COUNTED = ("an orthomosaic's run keeps no per-cell probabilities, so its people inside the volume are not "
                     "counted (its expected people on the whole mosaic are in its section)")


class VolumeEvidence:
    """Collects, per media of a report, its part in the flight's operational volume (module docstring)."""

    def __init__(self, flight: models.Flight):
        self.volume = flight.operational_volume or None
        self.footprints: list[dict] = []  # of analysed images
        self.images: list[dict] = []
        self.counts: list = []
        self.zones: list[dict] = []
        self.unseen: list[dict] = []  # media that add nothing to what is seen, and why

    def add(self, media: models.Media, item: dict, person: np.ndarray | None = None,
            label_ids: np.ndarray | None = None, metres_per_pixel: float | None = None,
            risk_cog: Path | None = None) -> None:
        """One chosen media of the report: ``item`` its report row; ``person`` the P(person) plane of its map of
        record (any resolution), or ``label_ids`` a certified label's class map; ``metres_per_pixel`` its scale;
        an orthomosaic's ``risk_cog``: its latest finished run's (None: no run finished)."""
        if self.volume is None or media.kind not in (MediaKind.IMAGE, MediaKind.ORTHO):
            return
        if media.kind == MediaKind.ORTHO:
            self._add_ortho(media, item, risk_cog)
            return
        georef = media_georef(media)
        if georef is None or georef["footprint"] is None:
            self.unseen.append({"media_id": media.id, "filename": media.filename,
                                "why": f"no footprint ({no_footprint_why(georef)}): where it lies is not known"})
            return
        if item.get("level_shares") is None:
            status = (item.get("prediction") or {}).get("status") or "no prediction"
            self.unseen.append({"media_id": media.id, "filename": media.filename,
                                "why": f"not analysed ({status}): its ground is not counted as seen"})
            return
        self.footprints.append(georef["footprint"])
        geometry = self.volume["geometry"]
        zones = photo_zone_features(georef, media.width, media.height, item.get("landing_zones") or [],
                                    media.filename, {"media_id": media.id})
        for z, inside in zip(zones, contains(geometry, [tuple(z["geometry"]["coordinates"]) for z in zones])):
            if inside:
                self.zones.append({"media_id": media.id, "filename": media.filename, "rank": z["properties"]["rank"],
                                   "lon": z["geometry"]["coordinates"][0], "lat": z["geometry"]["coordinates"][1],
                                   "radius_m": z["properties"]["radius_m"], "radius_px": z["properties"]["radius_px"],
                                   "score": z["properties"]["score"]})
        people = item.get("people") or {}
        plane = label_ids if label_ids is not None else person
        grid = plane.shape[:2] if plane is not None else (media.height, media.width)
        inside = pixel_mask(geometry, georef, grid)
        row = {"media_id": media.id, "filename": media.filename, "inside_share": float(inside.mean()),
               "zones_inside": sum(z["media_id"] == media.id for z in self.zones), "people": None}
        if not inside.any():
            row["excluded"] = "no part of the image lies inside the volume"
        elif people.get("people") is None or plane is None or not metres_per_pixel:
            row["excluded"] = people.get("excluded") or "no people count for this image"
        else:
            mpp = metres_per_pixel * media.width / grid[1]  # of the plane's cells
            got = density.count_people(label_ids, mpp, inside=inside) if label_ids is not None \
                else density.expected_people(person, (media.height, media.width), metres_per_pixel, inside=inside)
            self.counts.append(got)
            row |= {"people": round(got.count, 2), "people_low": round(got.low, 2), "people_high": round(got.high, 2),
                    "area_km2": got.area_km2, "density_per_km2": got.density_per_km2, "basis": people.get("basis")}
        self.images.append(row)

    def _add_ortho(self, media: models.Media, item: dict, risk_cog: Path | None) -> None:
        """An orthomosaic: the ground its run saw as covered, its zones inside; its people not counted."""
        georef = media_georef(media)
        if risk_cog is None or georef is None:
            why = (item.get("orthomosaic") or {}).get("no_run") or "no georeference"
            self.unseen.append({"media_id": media.id, "filename": media.filename,
                                "why": f"not analysed ({why}): its ground is not counted as seen"})
            return
        values = georef["values"]
        seen = seen_extent(risk_cog, values["transform"], values["crs"], media.width, media.height)
        if seen["geometry"] is None:
            self.unseen.append({"media_id": media.id, "filename": media.filename,
                                "why": "its run saw no ground (every cell outside the mosaic)"})
            return
        self.footprints.append(seen["geometry"])
        geometry = self.volume["geometry"]
        zones = (item.get("orthomosaic") or {}).get("landing_zones", {}).get("top", [])
        for z, inside in zip(zones, contains(geometry, [(z["lon"], z["lat"]) for z in zones])):
            if inside:
                self.zones.append({"media_id": media.id, "filename": media.filename, "rank": z["rank"],
                                   "lon": z["lon"], "lat": z["lat"], "radius_m": z["radius_m"],
                                   "radius_px": z["radius_px"], "score": z["score"]})
        self.images.append({
            "media_id": media.id, "filename": media.filename,
            "inside_share": coverage(seen["geometry"], [geometry])["covered_share"],  # of its seen ground
            "zones_inside": sum(z["media_id"] == media.id for z in self.zones), "people": None,
            "excluded": ORTHO_NOT_COUNTED,
            "extent": f"the ground its run saw: its risk COG's known cells on its {seen['overview']} overview, less "
                      f"one cell ({seen['cell_m']:.3g} m) where they border unknown ground (not its bounds)"})

    def section(self, person_recall: float | None) -> dict | None:
        """``report["sora"]["volume"]``: the volume's coverage, people and landing zones inside it, and what was
        not seen; None when the flight has no operational volume."""
        if self.volume is None:
            return None
        cover = coverage(self.volume["geometry"], self.footprints)
        people = density.summary(self.counts, person_recall)
        dens = people["density_per_km2"]
        people["expected_on_covered"] = round(dens * cover["covered_m2"] / 1e6, 2) if dens is not None else None
        people["method"] = COUNTED
        not_seen_m2 = round(cover["area_m2"] - cover["covered_m2"], 1)
        touching = [r for r in self.images if r["inside_share"] > 0]
        statements = []
        if not_seen_m2 > 0:
            statements.append(f"{not_seen_m2:,.0f} m² ({100 * (1 - cover['covered_share']):.1f} %) of the volume "
                              f"lies in no analysed image of this report: {NOT_SEEN}".replace(",", " "))
        statements += [f"{r['filename']}: inside the volume, but people are not counted: {r['excluded']}"
                       for r in touching if r["people"] is None]
        statements += [f"{u['filename']}: {u['why']}" for u in self.unseen]
        if not touching:
            statements.append("no analysed image of this report overlaps the volume")
        return {"filename": self.volume.get("filename"), "uploaded_by": self.volume.get("uploaded_by"),
                "uploaded_at": self.volume.get("uploaded_at"), "crs": cover["crs"], "area_m2": cover["area_m2"],
                "covered_m2": cover["covered_m2"], "covered_share": cover["covered_share"],
                "not_seen_m2": not_seen_m2, "images": self.images, "people": people, "landing_zones": self.zones,
                "not_seen": statements, "media_ids": [r["media_id"] for r in touching]}
