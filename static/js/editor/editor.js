// Mask correction editor of the viewer ('e'): brush, eraser, polygon, flood fill and superpixel wand over a
// label map, per-stroke undo/redo, save as a new label version (409 -> merge onto the newer one), submit
// and review. Reuses the viewer's viewport (wheel zooms; right/middle drag or space+drag pans). A video frame
// opened from its timeline is a media like an image (kind "frame"); "#edit" in the URL starts editing.
import { api, ApiError } from "../api.js";
import { el } from "../dom.js";
import { pct, rgb, taxonomy } from "../format.js";
import { CanvasView, decodeRgba, paletteU32 } from "./canvas_view.js";
import { History } from "./history.js";
import { LabelMap, UNLABELLED } from "./label_map.js";
import { addKeyHelp } from "../layer_view.js";
import { encodeGrayPng } from "./png.js";
import { capsule, floodFill, polygon, redChannel, superpixelIds } from "./tools.js";

const app = document.getElementById("viewer-app");
const mediaId = app.dataset.mediaId;
const W = Number(app.dataset.width);
const H = Number(app.dataset.height);
const { classes } = taxonomy();
const byId = (id) => document.getElementById(id);
const view = byId("viewport");
const stage = byId("stage");
const TOOLS = { b: "brush", x: "eraser", p: "polygon", g: "fill", w: "wand" };

const ed = {
  on: false, loading: null, tool: "brush", size: 12, cls: 3, eraseTo: "prediction", showing: "correction",
  map: null, history: new History(), view: null, parent: null, head: null, labels: [], sp: null,
  stroke: null, poly: [], space: false, digits: "", digitTimer: 0,
  stats: { moveMs: [], fillMs: [] },
};

/** Who reads the page: which buttons a version gets (the server refuses the rest anyway). */
const who = { username: byId("editor-card").dataset.username, role: byId("editor-card").dataset.role,
  canReview: byId("editor-card").dataset.canReview === "true",
  canLabel: byId("editor-card").dataset.canLabel === "true" };

const canvas = el("canvas", { id: "edit-canvas", class: "layer pixelated", hidden: true });
const svgNS = "http://www.w3.org/2000/svg";
const overlay = document.createElementNS(svgNS, "svg");
overlay.setAttribute("class", "layer edit-overlay");
overlay.setAttribute("viewBox", `0 0 ${W} ${H}`);
overlay.setAttribute("hidden", "");
const polyline = document.createElementNS(svgNS, "polyline");
const cursor = document.createElementNS(svgNS, "circle");
for (const node of [polyline, cursor]) {
  node.setAttribute("fill", "none");
  node.setAttribute("stroke", "#fff");
  node.setAttribute("vector-effect", "non-scaling-stroke");
  overlay.append(node);
}
stage.append(canvas, overlay);

// ---- UI -----------------------------------------------------------------------------------------------------
function message(text, cls = "meta", ...extra) {
  byId("editor-msg").replaceChildren(el("span", { class: cls }, text), ...extra);
}

function refreshUi() {
  if (byId("edit-toggle")) byId("edit-toggle").textContent = ed.on ? "Stop editing (e)" : "Edit mask (e)";
  byId("editor-tools").hidden = !ed.on;
  canvas.hidden = !ed.on;
  overlay.toggleAttribute("hidden", !ed.on);
  view.classList.toggle("editing", ed.on);
  for (const b of document.querySelectorAll("#editor-tools [data-tool]")) b.classList.toggle("active", b.dataset.tool === ed.tool);
  for (const b of document.querySelectorAll("#class-picker [data-class]")) b.classList.toggle("active", Number(b.dataset.class) === ed.cls);
  byId("brush-size").textContent = `${ed.size} px`;
  byId("show-toggle").textContent = ed.showing === "correction" ? "showing correction (t)" : "showing prediction (t)";
  byId("edited-count").textContent = ed.map ? `${ed.map.edited.toLocaleString()} px edited` : "";
  byId("undo").disabled = !ed.history.canUndo;
  byId("redo").disabled = !ed.history.canRedo;
  app.dataset.edited = ed.map ? ed.map.edited : 0;
}

function buildPicker() {
  byId("class-picker").replaceChildren(...classes.map((c) => el("button", {
    type: "button", "data-class": c.id, title: `${c.id} ${c.name}`, onclick: () => setClass(c.id),
  }, el("span", { class: "swatch", style: { background: rgb(c.color) } }), `${c.id} ${c.name}`)));
}

function setClass(id) {
  ed.cls = id;
  refreshUi();
}

function setTool(tool) {
  ed.tool = tool;
  ed.poly = [];
  drawPoly();
  refreshUi();
}

// ---- loading ------------------------------------------------------------------------------------------------
async function idsOf(url) {
  const img = await decodeRgba(url);
  if (img.width !== W || img.height !== H) throw new Error(`${url}: ${img.width}x${img.height}, expected ${W}x${H}`);
  return redChannel(img.data);
}

async function loadLabels() {
  ed.labels = await api(`/api/media/${mediaId}/labels`);
  renderVersions();
  return ed.labels.length ? ed.labels[ed.labels.length - 1] : null;
}

async function load() {
  while (!(app.dataset.ready === "true")) await new Promise((r) => setTimeout(r, 50));
  const viewer = window.groundriskViewer; // set by viewer.js, which may run after this module
  const pred = viewer.state.media.prediction;
  const t0 = performance.now();
  message("loading the full-resolution prediction…");
  const prediction = await idsOf(`/api/media/${mediaId}/data/classes.png?p=${pred.id}`);
  const head = await loadLabels();
  const base = head ? await idsOf(`/api/labels/${head.id}.png`) : prediction;
  ed.map = new LabelMap(W, H, prediction, base);
  ed.head = head;
  ed.parent = head ? `label:${head.id}` : `prediction:${pred.id}`;
  ed.view = new CanvasView(canvas, W, H, paletteU32(classes));
  ed.view.show(ed.map.labels);
  ed.map.listeners.push((indices) => {
    if (ed.showing === "correction") ed.view.update(indices);
    refreshUi();
  });
  message(head ? `editing v${head.version} (${head.status})` : "editing the prediction");
  ed.stats.loadMs = performance.now() - t0;
  app.dataset.editorReady = "true";
}

async function superpixels() {
  if (!ed.sp) {
    ed.sp = (async () => {
      message("computing superpixels…");
      const img = await decodeRgba(`/api/media/${mediaId}/superpixels.png`);
      message("superpixels ready");
      return superpixelIds(img.data, img.width, img.height, W, H);
    })();
  }
  return ed.sp;
}

async function toggle() {
  if (!who.canLabel) return; // the page offers no editor to this role
  ed.on = !ed.on;
  if (ed.on && !ed.loading) {
    ed.loading = load().catch((err) => {
      ed.loading = null;
      ed.on = false;
      message(err.message, "error");
      refreshUi();
    });
  }
  refreshUi();
}

// ---- painting -----------------------------------------------------------------------------------------------
function valueFor(tool) {
  if (tool !== "eraser") return ed.cls;
  return ed.eraseTo === "prediction" ? "prediction" : UNLABELLED;
}

function imagePoint(e) {
  const r = view.getBoundingClientRect();
  return window.groundriskViewer.viewport.toImage(e.clientX - r.left, e.clientY - r.top);
}

function ensureCorrectionShown() {
  if (ed.showing !== "correction") toggleShowing();
}

/** Brush/eraser from (x0, y0) to (x1, y1) within the current stroke; returns the time it took (ms). */
function strokeTo(x0, y0, x1, y1) {
  const t = performance.now();
  ed.map.paint(capsule(x0, y0, x1, y1, ed.size / 2, W, H), valueFor(ed.stroke.tool));
  const ms = performance.now() - t;
  ed.stats.moveMs.push(ms);
  return ms;
}

function commit() {
  ed.history.push(ed.map.end());
  refreshUi();
}

async function regionFill(x, y, tool) {
  const t = performance.now();
  const values = tool === "wand" ? await superpixels() : ed.map.labels;
  ed.map.begin();
  ed.map.paint(floodFill(values, W, H, x, y), ed.cls);
  commit();
  ed.stats.fillMs.push(performance.now() - t);
}

function drawPoly(hover) {
  const pts = hover ? [...ed.poly, hover] : ed.poly;
  polyline.setAttribute("points", pts.map((p) => p.join(",")).join(" "));
}

function closePoly() {
  if (ed.poly.length >= 3) {
    ed.map.begin();
    ed.map.paint(polygon(ed.poly, W, H), ed.cls);
    commit();
  }
  ed.poly = [];
  drawPoly();
}

view.addEventListener("pointerdown", (e) => {
  if (!ed.on || !ed.map || e.button !== 0 || ed.space) return; // other buttons / space+drag: the viewer pans
  e.stopPropagation();
  e.preventDefault();
  ensureCorrectionShown();
  const [x, y] = imagePoint(e);
  if (ed.tool === "brush" || ed.tool === "eraser") {
    view.setPointerCapture(e.pointerId);
    ed.stroke = { tool: ed.tool, x, y };
    ed.map.begin();
    strokeTo(x, y, x, y);
  } else if (ed.tool === "fill" || ed.tool === "wand") {
    regionFill(x, y, ed.tool);
  } else if (ed.tool === "polygon") {
    const first = ed.poly[0];
    const scale = window.groundriskViewer.viewport.scale;
    if (first && ed.poly.length >= 3 && Math.hypot(first[0] - x, first[1] - y) * scale < 8) closePoly();
    else ed.poly.push([x, y]);
    drawPoly();
  }
}, { capture: true });

view.addEventListener("pointermove", (e) => {
  if (!ed.on) return;
  const [x, y] = imagePoint(e);
  cursor.setAttribute("cx", x);
  cursor.setAttribute("cy", y);
  cursor.setAttribute("r", ["brush", "eraser"].includes(ed.tool) ? ed.size / 2 : 0);
  if (ed.tool === "polygon" && ed.poly.length) drawPoly([x, y]);
  if (!ed.stroke) return;
  strokeTo(ed.stroke.x, ed.stroke.y, x, y);
  ed.stroke.x = x;
  ed.stroke.y = y;
});

function endStroke() {
  if (!ed.stroke) return;
  ed.stroke = null;
  commit();
}
view.addEventListener("pointerup", endStroke);
view.addEventListener("pointercancel", endStroke);
view.addEventListener("dblclick", (e) => {
  if (ed.on && ed.tool === "polygon") {
    e.stopPropagation();
    ed.poly.pop(); // the second click of the double click added a duplicate vertex
    closePoly();
  }
}, { capture: true });
view.addEventListener("contextmenu", (e) => { if (ed.on) e.preventDefault(); });

// ---- undo, toggle, save, review ----------------------------------------------------------------------------
function undo() {
  endStroke();
  ed.history.undo(ed.map);
  refreshUi();
}

function redo() {
  ed.history.redo(ed.map);
  refreshUi();
}

function toggleShowing() {
  if (!ed.map) return;
  ed.showing = ed.showing === "correction" ? "prediction" : "correction";
  ed.view.show(ed.showing === "correction" ? ed.map.labels : ed.map.prediction);
  refreshUi();
}

async function save() {
  if (!ed.map) return;
  endStroke();
  const t0 = performance.now();
  const png = await encodeGrayPng(W, H, ed.map.labels);
  const body = new FormData();
  body.append("mask", new Blob([png], { type: "image/png" }), "mask.png");
  body.append("parent", ed.parent);
  message("saving…");
  try {
    const label = await api(`/api/media/${mediaId}/labels`, { method: "POST", body });
    ed.head = label;
    ed.parent = `label:${label.id}`;
    ed.map.base = Uint8Array.from(ed.map.labels);
    ed.map.edited = 0;
    await loadLabels();
    message(`saved v${label.version} (${pct(label.changed_share, 2)} changed from the prediction)`, "ok");
    app.dataset.savedLabel = label.id;
    ed.stats.saveMs = performance.now() - t0;
  } catch (err) {
    if (err instanceof ApiError && err.status === 409 && err.body && err.body.latest) {
      const latest = err.body.latest;
      message(`v${latest.version} by ${latest.author} was saved meanwhile. `, "error",
        el("button", { type: "button", id: "merge-newer", onclick: () => mergeOnto(latest) },
          `Merge my edits onto v${latest.version}`));
    } else {
      message(err.message, "error");
    }
  }
  refreshUi();
}

async function mergeOnto(latest) {
  const newer = await idsOf(`/api/labels/${latest.id}.png`);
  ed.map.rebase(newer);
  ed.history.clear();
  ed.head = latest;
  ed.parent = `label:${latest.id}`;
  await loadLabels();
  message(`your edits are applied onto v${latest.version}; save to keep them`);
  refreshUi();
}

async function act(path, json) {
  try {
    await api(path, { method: "POST", json });
    await loadLabels();
  } catch (err) {
    message(err.message, "error");
  }
}

function renderVersions() {
  const box = byId("label-versions");
  if (!ed.labels.length) return box.replaceChildren(el("p", { class: "meta" }, "no saved correction yet"));
  box.replaceChildren(...ed.labels.slice().reverse().map((l) => el("div", { class: "label-version", "data-label-id": l.id },
    el("span", { class: `badge ${l.status}` }, l.status),
    ` v${l.version} · ${l.author} · ${pct(l.changed_share, 2)} changed`,
    l.review_comment ? el("span", { class: "meta" }, ` · “${l.review_comment}”`) : null,
    ["draft", "rejected"].includes(l.status) && (l.author === who.username || who.role === "admin")
      ? el("button", { type: "button", class: "submit", onclick: () => act(`/api/labels/${l.id}/submit`) }, "Submit") : null,
    l.status === "submitted" && who.canReview && l.author !== who.username ? [
      el("button", { type: "button", class: "accept", onclick: () => act(`/api/labels/${l.id}/review`,
        { decision: "accept", comment: byId("review-comment").value }) }, "Accept"),
      el("button", { type: "button", class: "reject", onclick: () => act(`/api/labels/${l.id}/review`,
        { decision: "reject", comment: byId("review-comment").value }) }, "Reject")] : null)));
}

// ---- keys ---------------------------------------------------------------------------------------------------
function classDigit(d) {
  clearTimeout(ed.digitTimer);
  ed.digits += d;
  const n = Number(ed.digits);
  if (n < classes.length) setClass(n);
  if (ed.digits.length >= 2 || n * 10 >= classes.length) ed.digits = "";
  else ed.digitTimer = setTimeout(() => { ed.digits = ""; }, 700);
}

window.addEventListener("keydown", (e) => {
  if (e.target.closest && e.target.closest("input, select, textarea")) return;
  const key = e.key.toLowerCase();
  if (key === "e" && !e.ctrlKey && !e.metaKey && !e.altKey) toggle();
  else if (!ed.on) return;
  else if ((e.ctrlKey || e.metaKey) && key === "z") e.shiftKey ? redo() : undo();
  else if ((e.ctrlKey || e.metaKey) && key === "y") redo();
  else if ((e.ctrlKey || e.metaKey) && key === "s") save();
  else if (e.ctrlKey || e.metaKey || e.altKey) return;
  else if (TOOLS[key]) setTool(TOOLS[key]);
  else if (key === "[" || key === "]") {
    ed.size = Math.max(1, Math.min(400, Math.round(ed.size * (key === "]" ? 1.25 : 0.8)) + (key === "]" ? 1 : 0)));
    refreshUi();
  } else if (/^[0-9]$/.test(key)) classDigit(key);
  else if (key === "," || key === ".") setClass((ed.cls + (key === "." ? 1 : classes.length - 1)) % classes.length);
  else if (key === "t") toggleShowing();
  else if (key === "enter" && ed.tool === "polygon") closePoly();
  else if (key === "escape") { ed.poly = []; drawPoly(); }
  else if (key === " ") ed.space = true;
  else return;
  e.preventDefault();
  e.stopImmediatePropagation();
}, { capture: true });
window.addEventListener("keyup", (e) => { if (e.key === " ") ed.space = false; });

addKeyHelp("Mask editor (while open)", [
  ["b x p g w", "brush, eraser, polygon, flood fill, superpixel wand"],
  ["0-9 (two digits)", "pick a class by its id (e.g. 1 then 5: person)"], [", .", "previous / next class"],
  ["[ ]", "smaller / larger brush"], ["t", "show the prediction / the correction"],
  ["Enter · Esc", "close / drop the polygon"], ["Space + drag", "pan"],
  ["Ctrl+Z · Ctrl+Shift+Z", "undo / redo"], ["Ctrl+S", "save a new label version"],
  ["Home", "fit the image (0 is a class digit here)"]]);

/** Unsaved corrections: leaving the page (next/previous image, a link, reload, closing the tab) asks first. */
function unsaved() {
  return Boolean(ed.map && ed.map.edited > 0);
}
window.addEventListener("beforeunload", (e) => {
  if (!unsaved()) return;
  e.preventDefault();
  e.returnValue = ""; // the browser shows its own "leave page?" prompt
});

byId("edit-toggle")?.addEventListener("click", toggle);
byId("undo").addEventListener("click", undo);
byId("redo").addEventListener("click", redo);
byId("save").addEventListener("click", save);
byId("show-toggle").addEventListener("click", toggleShowing);
byId("erase-to").addEventListener("change", (e) => { ed.eraseTo = e.target.value; });
byId("edit-opacity").addEventListener("input", (e) => { canvas.style.opacity = e.target.value / 100; });
for (const b of document.querySelectorAll("#editor-tools [data-tool]")) b.addEventListener("click", () => setTool(b.dataset.tool));
canvas.style.opacity = byId("edit-opacity").value / 100;
buildPicker();
refreshUi();
loadLabels().catch(() => {});
if (location.hash === "#edit") toggle(); // opened to correct (a video frame from its timeline)
window.groundriskEditor = { ed, toggle, save, undo, redo, strokeTo, commit, setTool, setClass };
