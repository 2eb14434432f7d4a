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
known cells, not its bounds), its landing zones inside and its people inside from the run's people grid
(:func:`app.geo.orthomosaic.people_grid`: the expected person area and seen pixels of each block of the mosaic):
each block adds its people times the exact share of its seen cells inside the volume
(:func:`app.geo.volume.block_shares_inside`), i.e. its people are taken as spread evenly over its seen cells
(:data:`ORTHO_COUNTED`); the area is those seen cells' own. A run made before runs kept the grid has its people
inside the volume not counted (said in *Not seen*), as has a run outside the model's validated domain.
No HTTP, no database session: the flight's rows and the gathered report items in, a dict out.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app import models
from app.geo.features import photo_zone_features
from app.geo.volume import block_shares_inside, contains, coverage, pixel_mask, seen_extent
from app.risk import density
from app.services import orthomosaics
from app.services.geo import media_georef, no_footprint_why
from app.vocabulary import MediaKind

NOT_SEEN = ("nothing is known there from this imagery: no people, vehicles, structures or landing zones were "
            "observed on it, which is not evidence that there are none")
COUNTED = ("people counted on the cells of each analysed image that lie inside the volume, as the report counts "
           "them per image (expected count from the calibrated P(person); person regions of certified labels); "
           "overlapping images count their shared ground once each, in the people and the area alike")
ORTHO_NOT_COUNTED = ("its run was made before orthomosaic runs kept their people per block of the mosaic (and keeps "
                     "no per-cell probabilities), so its people inside the volume are not counted (its expected "
                     "people on the whole mosaic are in its section)")
ORTHO_COUNTED = ("an orthomosaic's people inside the volume come from its run's people grid: the expected people of "
                 "each {block} x {block} px block of the mosaic ({side:.3g} m a side), taken as spread evenly over "
                 "the block's seen cells, times the exact share of those cells inside the volume (full resolution, "
                 "a cell inside when its centre is); the area is those cells'; a block the volume's edge crosses "
                 "is so an approximation, one it holds whole is its run's count")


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
        """An orthomosaic: the ground its run saw as covered, its zones inside, its people inside from its run's
        people grid (module docstring)."""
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
        row = {"media_id": media.id, "filename": media.filename,
               "inside_share": coverage(seen["geometry"], [geometry])["covered_share"],  # of its seen ground
               "zones_inside": sum(z["media_id"] == media.id for z in self.zones), "people": None,
               "extent": f"the ground its run saw: its risk COG's known cells on its {seen['overview']} overview, less "
                         f"one cell ({seen['cell_m']:.3g} m) where they border unknown ground (not its bounds)"}
        people = item.get("people") or {}
        grid = orthomosaics.latest_run(media)[1].get("people_grid")
        if people.get("people") is None:
            row["excluded"] = people.get("excluded") or "its run kept no expected people"
        elif grid is None:
            row["excluded"] = ORTHO_NOT_COUNTED
        else:
            row |= self._ortho_people(geometry, risk_cog, values, grid)
        self.images.append(row)

    def _ortho_people(self, geometry: dict, risk_cog: Path, values: dict, grid: dict) -> dict:
        """An orthomosaic's people inside the volume from its run's people ``grid`` (module docstring): the row's
        figures, its count added to the volume's; or ``excluded`` when no seen cell of it lies inside."""
        size = grid["block_px"]
        shares = block_shares_inside(geometry, risk_cog, values["transform"], values["crs"], size, grid["rows"],
                                     grid["cols"])
        seen_px = float((shares * np.asarray(grid["seen_px"], float)).sum())
        if seen_px == 0:
            return {"excluded": "no cell of the ground its run saw lies inside the volume"}
        person_m2 = float((shares * np.asarray(grid["person_m2"], float)).sum())
        low_fp, high_fp = grid["footprint_range_m2"]
        got = density.ExpectedPeople(person_m2 / grid["footprint_m2"], person_m2 / high_fp, person_m2 / low_fp,
                                     person_m2, seen_px * grid["pixel_m2"] / 1e6)
        self.counts.append(got)
        return {"people": round(got.count, 2), "people_low": round(got.low, 2), "people_high": round(got.high, 2),
                "area_km2": got.area_km2, "density_per_km2": got.density_per_km2,
                "basis": ORTHO_COUNTED.format(block=size, side=size * grid["pixel_m2"] ** 0.5),
                "blocks": {"inside": int((shares == 1).sum()), "crossed": int(((shares > 0) & (shares < 1)).sum()),
                           "of": int(shares.size)}}

    def section(self, person_recall: float | None) -> dict | None:
        """``report["sora"]["volume"]``: the volume's coverage, people and landing zones inside it, and what was
        not seen; None when the flight has no operational volume."""
        if self.volume is None:
            return None
        cover = coverage(self.volume["geometry"], self.footprints)
        people = density.summary(self.counts, person_recall)
        dens = people["density_per_km2"]
        people["expected_on_covered"] = round(dens * cover["covered_m2"] / 1e6, 2) if dens is not None else None
        ortho = next((r["basis"] for r in self.images if r.get("blocks") and r["people"] is not None), None)
        people["method"] = COUNTED if ortho is None else f"{COUNTED}; {ortho}"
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
