// Viewer page: image + class/risk/confidence layers, opacity, keyboard toggles, zoom/pan over a preview
// pyramid (full resolution once zoomed in), swipe compare, hover readout, share bars, prev/next, table choice.
import { api } from "./api.js";
import { el } from "./dom.js";
import { pct, rgb, statusText, tableLabel, taxonomy } from "./format.js";
import { formatReadout, readout } from "./readout.js";
import { chooseLevel, Viewport } from "./viewport.js";

const app = document.getElementById("viewer-app");
const mediaId = app.dataset.mediaId;
const W = Number(app.dataset.width);
const H = Number(app.dataset.height);
const { classes, levels } = taxonomy();
const view = document.getElementById("viewport");
const stage = document.getElementById("stage");
const layersBox = document.getElementById("layers");
const LAYERS = ["class", "risk", "confidence"];
const KEYS = { 1: "class", c: "class", 2: "risk", r: "risk", 3: "confidence", f: "confidence" };
const vp = new Viewport(W, H);
const state = { media: null, tables: [], table: null, swipe: false, swipeAt: 0.5, grids: {}, shown: {} };
const byId = (id) => document.getElementById(id);

// ---- transform and pyramid levels -------------------------------------------------------------------------
let frame = 0;
let upgradeTimer = 0;
function render() {
  if (frame) return;
  frame = requestAnimationFrame(() => {
    frame = 0;
    stage.style.transform = vp.transform();
    byId("zoom-level").textContent = `zoom ${(100 * vp.scale).toFixed(0)}%`;
    applySwipe();
    clearTimeout(upgradeTimer);
    upgradeTimer = setTimeout(upgradeLevels, 120);
  });
}

function levelFor() {
  return chooseLevel(state.media.preview_sizes, Math.max(W, H), vp.neededSide(devicePixelRatio));
}

function withSize(url, level) {
  return level === Infinity ? url : `${url}${url.includes("?") ? "&" : "?"}size=${level}`;
}

/** Load `url` in the background and swap it into `img` once decoded (no flash of an empty layer). */
async function swap(img, url, level) {
  img.dataset.pending = url;
  const probe = new Image();
  probe.src = url;
  try {
    await probe.decode();
  } catch {
    return;
  }
  if (img.dataset.pending !== url) return;
  img.src = url;
  img.dataset.level = level;
  img.dataset.loadedUrl = url;
}

function want(img, base, level) {
  const current = Number(img.dataset.level || 0);
  const sameBase = img.dataset.base === base;
  if (sameBase && current >= level) return; // never trade down to a coarser level
  img.dataset.base = base;
  if (!sameBase) img.dataset.level = 0;
  swap(img, withSize(base, level), level);
}

function layerBase(layer) {
  const p = state.media.prediction;
  const table = layer === "risk" ? `&table=${state.table.id}` : "";
  return `/api/media/${mediaId}/layers/${layer}.png?p=${p.id}${table}`;
}

function upgradeLevels() {
  if (!state.media) return;
  const level = levelFor();
  want(byId("layer-image"), `/api/media/${mediaId}/image`, level);
  if (!done()) return;
  for (const layer of LAYERS) {
    if (state.shown[layer]) want(byId(`layer-${layer}`), layerBase(layer), Math.max(level, 1024));
  }
}

// ---- layers, opacity, swipe -------------------------------------------------------------------------------
const done = () => state.media && state.media.prediction && state.media.prediction.status === "done";

function setShown(layer, on) {
  state.shown[layer] = on;
  byId(`toggle-${layer}`).checked = on;
  byId(`layer-${layer}`).hidden = !on || !done();
  upgradeLevels();
}

function applyOpacity(layer) {
  byId(`layer-${layer}`).style.opacity = byId(`opacity-${layer}`).value / 100;
}

function applySwipe() {
  const handle = byId("swipe-handle");
  handle.hidden = !state.swipe;
  if (!state.swipe) {
    layersBox.style.clipPath = "";
    return;
  }
  const x = state.swipeAt * view.clientWidth;
  handle.style.left = `${x}px`;
  const left = Math.min(W, Math.max(0, vp.toImage(x, 0)[0]));
  layersBox.style.clipPath = `inset(0 0 0 ${left}px)`;
}

function setSwipe(on) {
  state.swipe = on;
  byId("toggle-swipe").checked = on;
  if (on && !state.shown.risk) setShown("risk", true);
  render();
}

// ---- data: media, tables, readout grids, shares, job -------------------------------------------------------
async function loadGrid(kind) {
  const res = await fetch(`/api/media/${mediaId}/data/${kind}.png?size=2048&p=${state.media.prediction.id}`);
  if (!res.ok) return null;
  const bitmap = await createImageBitmap(await res.blob(), { colorSpaceConversion: "none", premultiplyAlpha: "none" });
  const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
  const ctx = canvas.getContext("2d", { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  return ctx.getImageData(0, 0, bitmap.width, bitmap.height);
}

function renderShares() {
  const box = byId("shares");
  const risk = state.media.risk;
  if (!risk) {
    box.replaceChildren(el("p", { class: "meta" }, "available once the prediction is done"));
    return;
  }
  box.replaceChildren(...levels.map((lv) => el("div", { class: "share-row", title: lv.definition },
    el("span", { class: "share-label" }, `${lv.level} ${lv.name}`),
    el("span", { class: "share-track" }, el("span", { class: "share-fill",
      style: { width: pct(risk.level_shares[lv.level], 3), background: rgb(lv.color) } })),
    el("span", { class: "share-value" }, pct(risk.level_shares[lv.level])))),
  el("p", { class: "meta" }, `person share ${pct(risk.person_share, 2)}`));
}

function renderJob() {
  const p = state.media.prediction;
  byId("status").textContent = statusText(p);
  byId("status").className = `badge ${p ? p.status : ""}`;
  if (!p) return byId("job").replaceChildren(el("p", {}, "no prediction"));
  const rows = [el("p", {}, statusText(p))];
  if (p.job && !["done", "failed"].includes(p.status)) rows.push(el("progress", { max: 1, value: p.job.progress }));
  if (p.status === "failed") {
    rows.push(el("p", { class: "error" }, p.error || "failed"),
      el("button", { type: "button", id: "retry", onclick: retry }, "Retry"));
  }
  if (p.model_name) {
    rows.push(el("p", { class: "meta" }, `model ${p.model_name} ${p.model_version} · sha256 ${p.model_sha256.slice(0, 12)}`));
  }
  if (p.timings_ms) {
    rows.push(el("p", { class: "meta" }, Object.entries(p.timings_ms).map(([k, v]) => `${k} ${v} ms`).join(" · ")));
  }
  byId("job").replaceChildren(...rows);
}

async function retry() {
  await api(`/api/jobs/${state.media.prediction.job.id}/retry`, { method: "POST" });
  poll();
}

function setNav(id, target) {
  const a = byId(id);
  a.href = target ? `/media/${target}${location.search}` : "#";
  a.setAttribute("aria-disabled", target ? "false" : "true");
}

async function loadMedia() {
  const wasDone = done();
  state.media = await api(`/api/media/${mediaId}?table=${state.table.id}`);
  setNav("prev", state.media.prev_id);
  setNav("next", state.media.next_id);
  renderJob();
  renderShares();
  if (done() && !wasDone) {
    for (const layer of LAYERS) setShown(layer, state.shown[layer]);
    const [classGrid, confGrid] = await Promise.all([loadGrid("classes"), loadGrid("confidence")]);
    state.grids = { classGrid, confGrid };
    app.dataset.ready = "true";
  }
  upgradeLevels();
}

async function poll() {
  await loadMedia();
  const p = state.media.prediction;
  if (p && ["queued", "running"].includes(p.status)) setTimeout(poll, 800);
}

function showTable() {
  byId("table-shown").textContent = `showing ${tableLabel(state.table)}`;
  app.dataset.tableId = state.table.id;
}

async function loadTables() {
  state.tables = await api("/api/risk-tables");
  const wanted = Number(new URLSearchParams(location.search).get("table"));
  state.table = state.tables.find((t) => t.id === wanted) || state.tables.find((t) => t.is_default);
  const select = byId("table-select");
  select.replaceChildren(...state.tables.map((t) => el("option", { value: t.id, selected: t.id === state.table.id },
    tableLabel(t))));
  select.addEventListener("change", async () => {
    state.table = state.tables.find((t) => t.id === Number(select.value));
    const q = new URLSearchParams(location.search);
    q.set("table", state.table.id);
    history.replaceState(null, "", `?${q}`);
    showTable();
    await loadMedia();
  });
  showTable();
}

// ---- input ------------------------------------------------------------------------------------------------
function zoomBy(factor, cx = view.clientWidth / 2, cy = view.clientHeight / 2) {
  vp.zoomAt(factor, cx, cy);
  render();
}

function fit() {
  vp.fit(view.clientWidth, view.clientHeight);
  render();
}

view.addEventListener("wheel", (e) => {
  e.preventDefault();
  const r = view.getBoundingClientRect();
  zoomBy(Math.exp(-e.deltaY * 0.0015), e.clientX - r.left, e.clientY - r.top);
}, { passive: false });

let drag = null;
view.addEventListener("pointerdown", (e) => {
  view.setPointerCapture(e.pointerId);
  drag = { x: e.clientX, y: e.clientY, swipe: e.target.id === "swipe-handle" };
});
view.addEventListener("pointermove", (e) => {
  const r = view.getBoundingClientRect();
  if (drag && drag.swipe) {
    state.swipeAt = Math.min(1, Math.max(0, (e.clientX - r.left) / view.clientWidth));
    render();
  } else if (drag) {
    vp.panBy(e.clientX - drag.x, e.clientY - drag.y);
    drag.x = e.clientX;
    drag.y = e.clientY;
    render();
  }
  const [x, y] = vp.toImage(e.clientX - r.left, e.clientY - r.top);
  byId("readout").textContent = formatReadout(readout({ ...state.grids, tableLevels: state.table
    ? state.table.entries.map((e2) => e2.level) : [], classes, levels }, x, y, W, H));
});
view.addEventListener("pointerup", () => { drag = null; });
view.addEventListener("pointerleave", () => { byId("readout").textContent = ""; });

document.addEventListener("keydown", (e) => {
  if (e.target.closest("input, select, textarea") || e.ctrlKey || e.metaKey || e.altKey) return;
  const key = e.key.toLowerCase();
  if (KEYS[key]) setShown(KEYS[key], !state.shown[KEYS[key]]);
  else if (key === "s") setSwipe(!state.swipe);
  else if (key === "0") fit();
  else if (key === "+" || key === "=") zoomBy(1.25);
  else if (key === "-") zoomBy(0.8);
  else if (key === "arrowleft" && state.media && state.media.prev_id) byId("prev").click();
  else if (key === "arrowright" && state.media && state.media.next_id) byId("next").click();
  else return;
  e.preventDefault();
});

for (const layer of LAYERS) {
  state.shown[layer] = byId(`toggle-${layer}`).checked;
  byId(`toggle-${layer}`).addEventListener("change", (e) => setShown(layer, e.target.checked));
  byId(`opacity-${layer}`).addEventListener("input", () => applyOpacity(layer));
  applyOpacity(layer);
}
byId("toggle-swipe").addEventListener("change", (e) => setSwipe(e.target.checked));
stage.style.width = `${W}px`;
stage.style.height = `${H}px`;
new ResizeObserver(fit).observe(view);
window.groundriskViewer = { viewport: vp, render, state };
await loadTables();
fit();
poll();
