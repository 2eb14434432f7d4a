// The orthomosaic viewer (/media/{id} of an orthomosaic, templates/ortho.html): the image and its layers as
// 256 px tiles (/api/media/{id}/tiles/{layer}/{z}/{x}/{y}.png) on a Leaflet map in raster pixels
// (L.CRS.Simple, the vendored static/vendor/leaflet): at the largest zoom one tile pixel is one raster pixel, so
// a raster of any size pans and zooms like a photo. The layer selector and opacity drive the layer over the
// image; the run's job is polled until it is done. The page's entry (static/js/pages/ortho_page.js) calls
// `startOrthoViewer`.

import { api } from "./api.js";
import { showDomainBanner } from "./domain_banner.js";

export const TILE = 256;

/** The zoom showing a width x height raster at full resolution (app/geo/tiles.py max_zoom). */
export function maxZoom(width, height) {
  return Math.max(0, Math.ceil(Math.log2(Math.max(width, height) / TILE)));
}

/** The raster's bounds in L.CRS.Simple units ([[south, west], [north, east]]; y grows downwards). */
export function rasterBounds(width, height) {
  const f = 2 ** maxZoom(width, height);
  return [[-height / f, 0], [0, width / f]];
}

function statusText(media) {
  const pred = media.prediction;
  if (!pred) return "not run";
  if (pred.status === "done") return "run done";
  const job = pred.job;
  if (pred.status === "failed") return `run failed: ${job?.error ?? pred.error ?? ""}`;
  return job ? `${job.status}: ${job.stage ?? ""} (${Math.round(100 * (job.progress ?? 0))} %)` : pred.status;
}

/**
 * Build the map in `root` (#ortho-page) with Leaflet's `L`; resolves once the image layer is on the map.
 * Returns `{ map, layer() }`: the Leaflet map and the name of the layer shown over the image.
 */
export async function startOrthoViewer(root, L, { pollMs = 2000 } = {}) {
  const id = root.dataset.mediaId;
  const width = Number(root.dataset.width);
  const height = Number(root.dataset.height);
  const top = maxZoom(width, height);
  const bounds = L.latLngBounds(rasterBounds(width, height));
  const map = L.map(root.querySelector("#ortho-map"), { crs: L.CRS.Simple, minZoom: 0, maxZoom: top + 2,
                                                        maxBounds: bounds.pad(0.5), attributionControl: false });
  const options = { tileSize: TILE, minZoom: 0, maxNativeZoom: top, maxZoom: top + 2, bounds, noWrap: true };
  const tiles = (layer, extra = {}) => L.tileLayer(`/api/media/${id}/tiles/${layer}/{z}/{x}/{y}.png`,
                                                   { ...options, ...extra });
  tiles("image").addTo(map);
  map.fitBounds(bounds);
  const select = root.querySelector("#ortho-layer");
  const opacity = root.querySelector("#ortho-opacity");
  const status = root.querySelector("#ortho-status");
  let overlay = null;
  let done = null;

  function draw() {
    if (overlay) overlay.remove();
    overlay = null;
    if (done === null || select.value === "none") return;
    // a new run gets new URLs (its tiles replace the last run's in no cache)
    overlay = L.tileLayer(`/api/media/${id}/tiles/${select.value}/{z}/{x}/{y}.png?run=${done}`,
                          { ...options, opacity: Number(opacity.value) }).addTo(map);
  }

  select.addEventListener("change", draw);
  opacity.addEventListener("input", () => overlay?.setOpacity(Number(opacity.value)));

  async function poll() {
    const media = await api(`/api/media/${id}`);
    status.textContent = statusText(media);
    const pred = media.prediction;
    if (pred?.status === "done") {
      done = pred.id;
      showDomainBanner(pred.domain);
      draw();
      root.dataset.ready = "true";
    } else if (pred && pred.status !== "failed") {
      setTimeout(poll, pollMs);
    }
  }

  await poll();
  return { map, layer: () => (overlay ? select.value : "none") };
}
