// The flight map (/flights/{id}/map): photo and orthomosaic footprints from export.geojson on a Leaflet map (the
// vendored static/vendor/leaflet), filled in the colour of their highest risk level (hovered: the photo with its
// risk layer and its validated-domain check), each run orthomosaic's risk layer in place as Web Mercator tiles
// (/api/media/{id}/maptiles/risk/{z}/{x}/{y}.png: a layer of its own, toggled, on at first),
// landing zones as circles to scale, the probable people and vehicles as points in their level's colour (a layer
// of their own, toggled; a click gives their figures), the operational volume's outline with the part the imagery
// did not see in grey; a click on a footprint opens its viewer; analysts upload the volume (GeoJSON or KML) here. Without a basemap the map is blank ground with a scale bar and the
// cursor's coordinates; with GROUNDRISK_BASEMAP_URL its tiles lie underneath. The page's entry
// (static/js/pages/flight_map.js) calls `startFlightMap`.

import { api } from "./api.js";
import { el } from "./dom.js";
import { taxonomy } from "./format.js";

const UNKNOWN = "rgb(128, 128, 128)";

export function levelColour(level, levels) {
  const lv = levels.find((l) => l.level === level);
  return lv ? `rgb(${lv.color.join(", ")})` : UNKNOWN;
}

function footprintStyle(feature, levels) {
  const colour = levelColour(feature.properties.max_level, levels);
  return { color: colour, weight: 2, fillColor: colour, fillOpacity: 0.45 };
}

const AREA_STYLES = {
  operational_volume: { color: "#143cdc", weight: 3, fill: false, dashArray: "8 5" },
  not_seen: { stroke: false, fillColor: "#5a5a5a", fillOpacity: 0.35 },
};

export function volumeText(v, zones) {
  if (!v) return "No operational volume: upload its GeoJSON or KML polygon to see how much of it the imagery covers.";
  const pct = (100 * v.covered_share).toFixed(1);
  const unseen = Math.max(0, v.area_m2 - v.covered_m2);
  return `Operational volume ${v.filename}: ${pct} % seen by the imagery (${Math.round(v.covered_m2)} of ` +
    `${Math.round(v.area_m2)} m²); not seen: ${Math.round(unseen)} m², shown in grey. ` +
    `${v.points_inside} of ${zones} landing zone${zones === 1 ? "" : "s"} inside.`;
}

async function uploadVolume(flightId, input, error) {
  const body = new FormData();
  body.append("file", input.files[0]);
  try {
    await api(`/api/flights/${flightId}/volume`, { method: "PUT", body });
    globalThis.location.reload();
  } catch (exc) {
    error.textContent = exc.message;
  }
}

/** A footprint's validated-domain line ("" when its prediction was not checked). */
export function domainText(domain) {
  if (!domain || domain.in_domain === null || domain.in_domain === undefined) return "";
  return domain.in_domain ? domain.summary : `Warning: ${domain.summary}`;
}

function popup(p) {
  const predicted = p.max_level !== null && p.max_level !== undefined;
  const level = predicted ? `max level ${p.max_level}` : "not predicted yet";
  const gsd = p.gsd_cm ? ` · GSD ${p.gsd_cm.toFixed(2)} cm/px` : "";
  const domain = domainText(p.domain);
  // the photo under the cursor with its risk layer over it (the viewer's overlay, its small preview; an
  // orthomosaic's: its run's risk COG's overview over the image's)
  const layer = predicted ? el("img", { class: "map-layer", alt: `risk layer of ${p.name}`, width: 192,
                                        src: `/api/media/${p.media_id}/layers/overlay.png?size=256` }) : null;
  return el("div", {}, el("a", { href: p.url }, p.name), el("br"), `${level}${gsd}`,
            domain ? el("div", { class: p.domain.in_domain ? "map-domain" : "map-domain warn" }, domain) : null,
            layer ? el("br") : null, layer);
}

/** What a probable person or vehicle's popup says, line by line (export.geojson's probable_object properties). */
export function objectLines(p) {
  const head = `probable ${p.object} (${p.class}) · level ${p.level}`;
  const e = p.expected;
  const count = e ? `expected people ${e.expected.toFixed(2)} (interval ${e.low.toFixed(2)}–${e.high.toFixed(2)})`
    : (p.count_note ?? "no expected count");
  const area = `${p.pixels} px, ${p.area_m2.toFixed(2)} m²` +
    (p.mean_p !== null && p.mean_p !== undefined ? ` · mean p(${p.class}) ${p.mean_p.toFixed(2)}` : "");
  return [head, count, area, `from the ${p.map}`];
}

function objectMarker(L, f, levels) {
  const [lng, lat] = f.geometry.coordinates;
  const p = f.properties;
  const colour = levelColour(p.level, levels);
  const person = p.object === "person";
  const mark = L.circleMarker([lat, lng], { radius: person ? 6 : 5, color: person ? "#fff" : "#222", weight: 2,
                                            fillColor: colour, fillOpacity: 0.95,
                                            className: `map-object map-object-${p.object}` });
  const lines = objectLines(p);
  mark.bindTooltip(`${lines[0]} · ${lines[1]}`);
  mark.bindPopup(() => el("div", { class: "map-object-popup" }, el("a", { href: p.url }, p.name),
                          ...lines.map((line) => el("div", {}, line))));
  return mark;
}

/** Each orthomosaic's risk layer in place: its Web Mercator tiles (the run's risk COG warped, the worst level of
 * every cell a tile pixel meets) from zoom 0 to its TileJSON's maxzoom (two past its native resolution; the map
 * zoomed further scales them up), drawn only over its bounds; its footprint keeps its outline, its fill made clear
 * while the layer is shown. Resolves to the layer group (empty without a finished orthomosaic run). */
async function orthoRiskLayers(L, map, shapes) {
  const group = L.layerGroup();
  const orthos = shapes.filter((shape) => {
    const p = shape.feature.properties;
    return p.media_kind === "ortho" && p.max_level !== null && p.max_level !== undefined;
  });
  const placed = await Promise.all(orthos.map(async (shape) => {
    const id = shape.feature.properties.media_id;
    const doc = await api(`/api/media/${id}/maptiles/risk.json`).catch(() => null);  // a run since replaced
    if (!doc) return null;
    const [west, south, east, north] = doc.bounds;
    L.tileLayer(doc.tiles[0], { bounds: L.latLngBounds([south, west], [north, east]), minZoom: doc.minzoom,
                                maxNativeZoom: doc.maxzoom, maxZoom: map.getMaxZoom(), opacity: 0.85,
                                zIndex: 2, className: "map-ortho-risk" }).addTo(group);  // over a basemap
    return shape;
  }));
  const covered = placed.filter(Boolean);
  const show = (on) => {
    if (on) group.addTo(map);
    else group.remove();
    for (const shape of covered) shape.setStyle({ fillOpacity: on ? 0 : 0.45 });
  };
  return { group, count: covered.length, show };
}

/** The map of #flight-map-page (Leaflet's `L` loaded before): footprints, zones, the volume and its upload. */
export async function startFlightMap() {
  const root = document.getElementById("flight-map-page");
  const L = globalThis.L;
  const { levels } = taxonomy();
  const map = L.map("flight-map", { zoomSnap: 0.25, maxZoom: 24 });
  map.setView([0, 0], 2);
  const basemap = root.dataset.basemapUrl;
  if (basemap) L.tileLayer(basemap, { maxZoom: 24, maxNativeZoom: 19 }).addTo(map);
  L.control.scale({ metric: true, imperial: false }).addTo(map);
  const cursor = document.getElementById("map-cursor");
  map.on("mousemove", (e) => {
    cursor.textContent = `${e.latlng.lat.toFixed(6)}°, ${e.latlng.lng.toFixed(6)}° (WGS 84)`;
  });
  const fc = await api(`/api/flights/${root.dataset.flightId}/export.geojson`);
  const footprints = fc.features.filter((f) => f.properties.kind === "footprint");
  const zones = fc.features.filter((f) => f.properties.kind === "landing_zone");
  const areas = fc.features.filter((f) => f.properties.kind in AREA_STYLES);
  const areaLayer = L.geoJSON({ type: "FeatureCollection", features: areas }, {
    style: (f) => AREA_STYLES[f.properties.kind], interactive: false }).addTo(map);
  const layer = L.geoJSON({ type: "FeatureCollection", features: footprints }, {
    style: (f) => footprintStyle(f, levels),
    onEachFeature: (f, shape) => {
      shape.bindTooltip(popup(f.properties), { sticky: true });
      shape.on("click", () => { globalThis.location.assign(f.properties.url); });
    },
  }).addTo(map);
  layer.eachLayer((shape) => {
    shape.getElement()?.setAttribute("data-media-id", shape.feature.properties.media_id);
  });
  const orthoRisk = await orthoRiskLayers(L, map, layer.getLayers());
  const orthoToggle = document.getElementById("map-ortho-risk");
  document.getElementById("map-ortho-count").textContent = String(orthoRisk.count);
  orthoToggle.addEventListener("change", () => orthoRisk.show(orthoToggle.checked));
  for (const z of zones) {
    const [lng, lat] = z.geometry.coordinates;
    const radius = z.properties.radius_m;
    const mark = radius ? L.circle([lat, lng], { radius, color: "#fff", weight: 2, fillOpacity: 0.2 })
      : L.circleMarker([lat, lng], { radius: 6, color: "#fff", weight: 2 });
    mark.bindTooltip(`${z.properties.name}${radius ? ` · radius ${radius} m` : ""}`).addTo(map);
  }
  const objects = fc.features.filter((f) => f.properties.kind === "probable_object");
  const objectLayer = L.layerGroup(objects.map((f) => objectMarker(L, f, levels))).addTo(map);
  const toggle = document.getElementById("map-objects");
  document.getElementById("map-objects-count").textContent = String(objects.length);
  toggle.addEventListener("change", () => {
    if (toggle.checked) objectLayer.addTo(map);
    else objectLayer.remove();
  });
  const bounds = layer.getBounds();
  if (areas.length) bounds.extend(areaLayer.getBounds());
  if (bounds.isValid()) map.fitBounds(bounds, { padding: [24, 24] });
  orthoRisk.show(orthoToggle.checked);  // once in view: no tiles asked for the first view
  document.getElementById("volume-summary").textContent = volumeText(fc.properties.operational_volume, zones.length);
  const input = document.getElementById("volume-file");
  input?.addEventListener("change", () => uploadVolume(root.dataset.flightId, input,
                                                       document.getElementById("volume-error")));
  const missing = fc.properties.not_drawn || [];
  document.getElementById("map-summary").textContent =
    `${footprints.length} footprint${footprints.length === 1 ? "" : "s"}, ${zones.length} landing zone` +
    `${zones.length === 1 ? "" : "s"}, ${objects.length} probable ${objects.length === 1 ? "person or vehicle" :
      "people and vehicles"}; ${missing.length} photo${missing.length === 1 ? "" : "s"} without a footprint`;
  document.getElementById("not-drawn-count").textContent = String(missing.length);
  document.getElementById("not-drawn-list").replaceChildren(
    ...missing.map((m) => el("li", {}, el("a", { href: `/media/${m.media_id}` }, m.filename), `: ${m.why}`)));
  root.dataset.ready = "true";
}
