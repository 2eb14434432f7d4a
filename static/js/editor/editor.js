// Mask correction editor of the viewer ('e'): brush, eraser, polygon, flood fill and superpixel wand over a
// label map; model-assisted tools (take the predicted segment, accept the prediction in a polygon, GrabCut in
// a box seeded by the model's probabilities, jump to the next review region); per-stroke undo/redo,
// save as a new label version (409 -> merge onto the newer one), submit and review. Reuses the viewer's viewport (wheel zooms; right/middle drag or space+drag pans). A video frame
// opened from its timeline is a media like an image (kind "frame"); "#edit" in the URL starts editing.
// Unsaved edits are autosaved in the browser (drafts.js) and offered back when the editor opens the media again.
import { api, ApiError, csrfToken } from "../api.js";
import { el } from "../dom.js";
import { pct, rgb, taxonomy } from "../format.js";
import { CanvasView, decodeRgba, paletteU32 } from "./canvas_view.js";
import { History } from "./history.js";
import { LabelMap, UNLABELLED } from "./label_map.js";
import { addKeyHelp } from "../layer_view.js";
import { MAX_SCALE } from "../viewport.js";
import { idCounts, imageBox, maskIndices, predictedSegment, uncertainRegions, viewForBox } from "./assist.js";
import { Autosave, carryOver, changedIndices, draftLabels, DraftStore, idbBackend, offerFor } from "./drafts.js";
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
const TOOLS = { b: "brush", x: "eraser", p: "polygon", g: "fill", w: "wand", m: "segment", a: "accept", k: "grabcut" };
const POLYGON_TOOLS = ["polygon", "accept"]; // accept: the polygon's pixels take the model's classes

const ed = {
  on: false, loading: null, tool: "brush", size: 12, cls: 3, eraseTo: "prediction", showing: "correction",
  map: null, history: new History(), view: null, parent: null, head: null, labels: [], sp: null, predictionId: null,
  stroke: null, poly: [], space: false, digits: "", digitTimer: 0,
  spCounts: null, drag: null, cut: null, cutBusy: false, uncertain: null, uncertainAt: -1, outlineTimer: 0,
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
const cutBox = document.createElementNS(svgNS, "rect"); // the GrabCut box being dragged / refined
const scribble = document.createElementNS(svgNS, "polyline"); // a GrabCut scribble being drawn
const outline = document.createElementNS(svgNS, "rect"); // the review region jumped to ('n'), briefly
cutBox.setAttribute("class", "cut-box");
scribble.setAttribute("class", "scribble");
outline.setAttribute("class", "uncertain-outline");
for (const node of [polyline, cursor, cutBox, scribble, outline]) {
  node.setAttribute("fill", "none");
  node.setAttribute("stroke", "#fff");
  node.setAttribute("vector-effect", "non-scaling-stroke");
  overlay.append(node);
}
for (const node of [cutBox, scribble, outline]) node.setAttribute("visibility", "hidden");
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
  endCut();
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
  window.groundriskViewer?.compare?.refresh().catch(() => {});
  return ed.labels.length ? ed.labels[ed.labels.length - 1] : null;
}

async function load() {
  while (!(app.dataset.ready === "true")) await new Promise((r) => setTimeout(r, 50));
  const viewer = window.groundriskViewer; // set by viewer.js, which may run after this module
  const pred = viewer.state.media.prediction;
  const t0 = performance.now();
  message("loading the full-resolution prediction…");
  // the model's classes (not the map of record): erase-to-prediction and the assisted tools use them
  const prediction = await idsOf(`/api/media/${mediaId}/data/classes.png?p=${pred.id}&source=prediction`);
  const head = await loadLabels();
  const base = head ? await idsOf(`/api/labels/${head.id}.png`) : prediction;
  ed.map = new LabelMap(W, H, prediction, base);
  ed.predictionId = pred.id;
  ed.head = head;
  ed.parent = head ? `label:${head.id}` : `prediction:${pred.id}`;
  ed.view = new CanvasView(canvas, W, H, paletteU32(classes));
  ed.view.show(ed.map.labels);
  ed.map.listeners.push((indices) => {
    if (ed.showing === "correction") ed.view.update(indices);
    autosave.changed();
    refreshUi();
  });
  message(head ? `editing v${head.version} (${head.status})` : "editing the prediction");
  ed.stats.loadMs = performance.now() - t0;
  await offerDraft();
  app.dataset.editorReady = "true";
}

// ---- drafts: the unsaved edit autosaved in the browser, offered back (never applied silently) --------------
const drafts = new DraftStore(idbBackend(), { username: who.username, mediaId, width: W, height: H,
  encode: encodeGrayPng });
const draftMeta = () => ({ parentVersion: ed.head ? ed.head.version : null, edited: ed.map.edited });
const autosave = new Autosave({
  async save({ stale }) {
    if (!unsaved()) return autosave.discard();
    const d = await drafts.save(ed.map.labels, ed.parent, { ...draftMeta(), stale });
    if (d) app.dataset.draftSaved = d.savedAt;
  },
  async discard() {
    await drafts.clear();
    delete app.dataset.draftSaved;
  },
  saveNow() { // page hide: the write is issued before this returns (no encoding, no waiting on a store)
    if (!unsaved()) return autosave.discard();
    return drafts.saveNow(ed.map.labels, ed.parent, draftMeta()).then((d) => { app.dataset.draftSaved = d.savedAt; });
  },
});

const when = (t) => new Date(t).toLocaleString();
const versionName = (draft) => (draft.parentVersion ? `v${draft.parentVersion}` : "the prediction");

async function offerDraft() {
  let draft;
  try {
    draft = await drafts.load();
  } catch {
    return; // no browser storage: nothing to offer
  }
  const kind = offerFor(draft, mediaId, ed.parent);
  if (!kind) return;
  autosave.hold(); // the stored draft stays as it is until restored or discarded
  ed.draft = { draft, kind };
  byId("draft-text").textContent = kind === "same"
    ? `Unsaved edits from ${when(draft.savedAt)} (${draft.edited.toLocaleString()} px over ${versionName(draft)}) were kept in this browser.`
    : `Unsaved edits from ${when(draft.savedAt)} are based on an older version (${versionName(draft)}); `
      + `${ed.head ? `v${ed.head.version}` : "the prediction"} is current. Restore them onto it?`;
  byId("draft-restore").textContent = kind === "same" ? `Restore unsaved edits from ${when(draft.savedAt)}`
    : "Restore onto the current version";
  byId("draft-offer").hidden = false;
  app.dataset.draftOffer = kind;
}

function closeOffer() {
  ed.draft = null;
  byId("draft-offer").hidden = true;
  delete app.dataset.draftOffer;
}

/** The map the draft's parent was (for a draft over an older version), or null when it cannot be had. */
async function draftParentIds(parent) {
  const [kind, id] = parent.split(":");
  if (kind === "label") return idsOf(`/api/labels/${id}.png`);
  const pred = window.groundriskViewer.state.media.prediction;
  return pred && String(pred.id) === id ? ed.map.prediction : null;
}

/** Restore the offered draft as one undoable command (the editor is then dirty). */
async function restoreDraft() {
  if (!ed.draft) return;
  const { draft, kind } = ed.draft;
  try {
    const decodePng = async (png) => redChannel((await decodeRgba(new Blob([png], { type: "image/png" }))).data);
    const labels = await draftLabels(draft, decodePng); // raw when stored on page hide
    let target = labels;
    let note = "";
    if (kind === "older") {
      const parentIds = await draftParentIds(draft.parent);
      if (parentIds) target = carryOver(ed.map.labels, labels, parentIds);
      else note = " (its version is gone: the whole draft replaces the map)";
    }
    ensureCorrectionShown();
    ed.map.begin();
    ed.map.paint(changedIndices(ed.map.labels, target), target);
    commit();
    closeOffer();
    autosave.release();
    autosave.changed(); // stored again over the current parent
    message(`restored the unsaved edits from ${when(draft.savedAt)}${note}; Ctrl+Z undoes them`, "ok");
  } catch (err) {
    message(`the draft could not be restored: ${err.message}`, "error");
  }
}

async function discardDraft() {
  closeOffer();
  await autosave.clear();
  autosave.release();
  if (unsaved()) autosave.changed(); // edits made while the offer was open are stored as usual
  message("discarded the unsaved edits");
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

/** Superpixel ids with their pixel counts (the predicted segment grows to them). */
async function superpixelsCounted() {
  const ids = await superpixels();
  ed.spCounts ||= idCounts(ids);
  return { ids, counts: ed.spCounts };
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

/** 'm': the model's connected segment under (x, y), optionally grown to superpixels, takes the current class. */
async function takeSegment(x, y) {
  const t = performance.now();
  const grow = byId("segment-grow").checked ? await superpixelsCounted() : null;
  ed.map.begin();
  ed.map.paint(predictedSegment(ed.map.prediction, W, H, x, y, grow), ed.cls);
  commit();
  ed.stats.fillMs.push(performance.now() - t);
}

// ---- GrabCut ('k'): drag a box; Shift+drag marks the object, Alt+drag the background, and cuts again -----------
const clampX = (v) => Math.max(0, Math.min(W, v)), clampY = (v) => Math.max(0, Math.min(H, v));

function boxOf(a, b) {
  return [clampX(Math.min(a[0], b[0])), clampY(Math.min(a[1], b[1])), clampX(Math.max(a[0], b[0])), clampY(Math.max(a[1], b[1]))];
}

function drawCutBox(box) {
  cutBox.setAttribute("visibility", box ? "visible" : "hidden");
  if (!box) return;
  cutBox.setAttribute("x", box[0]);
  cutBox.setAttribute("y", box[1]);
  cutBox.setAttribute("width", box[2] - box[0]);
  cutBox.setAttribute("height", box[3] - box[1]);
}

function endCut() {
  ed.cut = null;
  ed.drag = null;
  drawCutBox(null);
  scribble.setAttribute("visibility", "hidden");
}

function startDrag(e, x, y) {
  view.setPointerCapture(e.pointerId);
  const kind = ed.cut && (e.shiftKey || e.altKey) ? (e.shiftKey ? "fg" : "bg") : "box";
  ed.drag = { kind, start: [x, y], points: [[x, y]] };
  scribble.setAttribute("class", `scribble ${kind}`);
}

function moveDrag(x, y) {
  const d = ed.drag;
  if (d.kind === "box") return drawCutBox(boxOf(d.start, [x, y]));
  const [px, py] = d.points[d.points.length - 1];
  const steps = Math.ceil(Math.hypot(x - px, y - py) / 2); // a point every 2 image px along the drag
  for (let k = 1; k <= steps; k++) d.points.push([px + ((x - px) * k) / steps, py + ((y - py) * k) / steps]);
  scribble.setAttribute("visibility", "visible");
  scribble.setAttribute("points", d.points.map((p) => p.join(",")).join(" "));
}

function endDrag(x, y) {
  const d = ed.drag;
  ed.drag = null;
  if (d.kind === "box") {
    const box = boxOf(d.start, [x, y]);
    if (box[2] - box[0] < 4 || box[3] - box[1] < 4) return drawCutBox(ed.cut ? ed.cut.box : null);
    ed.cut = { box, fg: [], bg: [], cmd: null };
  } else {
    const [x0, y0, x1, y1] = ed.cut.box;
    const inImage = d.points.filter(([px, py]) => px >= 0 && py >= 0 && px < W && py < H);
    const keep = d.kind === "fg" ? inImage.filter(([px, py]) => px >= x0 && py >= y0 && px < x1 && py < y1) : inImage;
    ed.cut[d.kind] = [...ed.cut[d.kind], ...keep].slice(-4096);
  }
  drawCutBox(ed.cut.box);
  runCut();
}

/** Ask the server for the GrabCut of the current box and scribbles; paint it in the current class as one
 * command, replacing the previous cut of the same box when that is still the last command. */
async function runCut() {
  if (ed.cutBusy || !ed.cut) return;
  ed.cutBusy = true;
  const cut = ed.cut;
  const t = performance.now();
  message("GrabCut…");
  try {
    const res = await fetch(`/api/media/${mediaId}/assist/grabcut`, { method: "POST", body: JSON.stringify(
      { box: cut.box, fg: cut.fg, bg: cut.bg }),
    headers: { "Content-Type": "application/json", Accept: "image/png", "X-CSRF-Token": csrfToken() } });
    if (!res.ok) {
      const body = await res.json().catch(() => null);
      throw new Error(body && typeof body.detail === "string" ? body.detail : `GrabCut: ${res.status}`);
    }
    const seed = res.headers.get("X-Assist-Seed") || "box";
    const img = await decodeRgba(await res.blob());
    if (img.width !== W || img.height !== H) throw new Error(`GrabCut mask ${img.width}x${img.height}, expected ${W}x${H}`);
    const done = ed.history.done;
    if (cut.cmd && done[done.length - 1] === cut.cmd) ed.history.undo(ed.map); // a refinement replaces its cut
    ed.map.begin();
    ed.map.paint(maskIndices(img.data), ed.cls);
    cut.cmd = ed.map.end();
    ed.history.push(cut.cmd);
    refreshUi();
    ed.stats.cutMs = performance.now() - t;
    message(`GrabCut (${seed}): Shift+drag marks more of the object, Alt+drag background`);
  } catch (err) {
    message(err.message, "error");
  } finally {
    ed.cutBusy = false;
  }
}

// ---- the next region to review ('n', Shift+N back) --------------------------------------------------------
/**
 * The low-confidence regions of the prediction's confidence map, weighted by its risk levels (assist.js
 * uncertainRegions), as image-px boxes; fetched once. Only the fallback of reviewRegions.
 */
async function confidenceRegions() {
  if (!ed.uncertain) {
    ed.uncertain = (async () => {
      const v = window.groundriskViewer.state;
      const q = `size=1024&p=${ed.predictionId}&source=prediction`;
      const [conf, risk] = await Promise.all([decodeRgba(`/api/media/${mediaId}/data/confidence.png?${q}`),
        decodeRgba(`/api/media/${mediaId}/data/risk.png?${q}&table=${v.table.id}&rule=${v.rule}&buffers=none`)]);
      const same = risk.width === conf.width && risk.height === conf.height;
      const regions = uncertainRegions(redChannel(conf.data), same ? redChannel(risk.data) : null, conf.width, conf.height);
      const fx = W / conf.width, fy = H / conf.height;
      return regions.map((r) => ({ ...r, box: [r.box[0] * fx, r.box[1] * fy, r.box[2] * fx, r.box[3] * fy] }));
    })().catch((err) => {
      ed.uncertain = null;
      throw err;
    });
  }
  return ed.uncertain;
}

/**
 * What 'n' walks, most worth a look first: {source, regions: [{box (image px), summary}]}. The server's review
 * regions (the media JSON's `review`, app/risk/review.py), in its order: one ranking with the gallery's review
 * priority and the viewer's region buttons. `review` scores the media's latest prediction, the one `load` read
 * (a video frame may get a newer one from another run while the editor is open: then null, there being no
 * review of an older prediction to fetch). Where the server scored no probabilities (none stored), the
 * client-side low-confidence regions of the confidence map.
 */
async function reviewRegions() {
  const media = window.groundriskViewer.state.media;
  if (media.prediction.id !== ed.predictionId) return null;
  const review = media.review;
  if (review?.basis === "probabilities") {
    return { source: "review", regions: review.regions.map((g) => ({ box: imageBox(g, W, H),
      summary: `${pct(g.share, 0)} of the review priority`
        + (g.confidence != null ? `, mean confidence ${pct(g.confidence, 0)}` : "")
        + (g.high_share ? `, ${pct(g.high_share, 0)} at risk level 4-5` : "") })) };
  }
  return { source: "confidence", regions: (await confidenceRegions()).map((r) => ({ box: r.box,
    summary: `mean confidence ${pct(r.confidence)}` + (r.highRisk ? `, ${pct(r.highRisk)} at risk level 4-5` : "")
      + " (the confidence map: no stored probabilities for a review priority)" })) };
}

async function nextUncertain(step) {
  let found;
  try {
    found = await reviewRegions();
  } catch (err) {
    return message(err.message, "error");
  }
  if (!found) return message("a newer prediction of this media arrived: reload the page to review it", "error");
  const { source, regions } = found;
  if (!regions.length) {
    return message(source === "review" ? "no region of high review priority in this image"
      : "no low-confidence region in this image");
  }
  ed.uncertainAt = (ed.uncertainAt + step + regions.length) % regions.length;
  const r = regions[ed.uncertainAt];
  const viewer = window.groundriskViewer;
  Object.assign(viewer.viewport, viewForBox(r.box, view.clientWidth, view.clientHeight,
    { maxScale: MAX_SCALE, minScale: viewer.viewport.minScale }));
  viewer.render();
  outline.setAttribute("x", r.box[0]);
  outline.setAttribute("y", r.box[1]);
  outline.setAttribute("width", r.box[2] - r.box[0]);
  outline.setAttribute("height", r.box[3] - r.box[1]);
  outline.setAttribute("visibility", "visible");
  clearTimeout(ed.outlineTimer);
  ed.outlineTimer = setTimeout(() => outline.setAttribute("visibility", "hidden"), 1500);
  app.dataset.uncertain = `${ed.uncertainAt + 1}/${regions.length}`;
  app.dataset.uncertainSource = source;
  message(`${source === "review" ? "review region" : "low-confidence region"} ${ed.uncertainAt + 1} of `
    + `${regions.length}: ${r.summary}`);
}

function drawPoly(hover) {
  const pts = hover ? [...ed.poly, hover] : ed.poly;
  polyline.setAttribute("points", pts.map((p) => p.join(",")).join(" "));
}

function closePoly() {
  if (ed.poly.length >= 3) {
    ed.map.begin();
    ed.map.paint(polygon(ed.poly, W, H), ed.tool === "accept" ? ed.map.prediction : ed.cls);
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
  } else if (ed.tool === "segment") {
    takeSegment(x, y);
  } else if (ed.tool === "grabcut") {
    startDrag(e, x, y);
  } else if (POLYGON_TOOLS.includes(ed.tool)) {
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
  if (POLYGON_TOOLS.includes(ed.tool) && ed.poly.length) drawPoly([x, y]);
  if (ed.drag) moveDrag(x, y);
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
view.addEventListener("pointerup", (e) => {
  if (ed.drag) endDrag(...imagePoint(e));
  endStroke();
});
view.addEventListener("pointercancel", () => {
  if (ed.drag) endCut();
  endStroke();
});
view.addEventListener("dblclick", (e) => {
  if (ed.on && POLYGON_TOOLS.includes(ed.tool)) {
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
    if (ed.draft) closeOffer(); // saved over: the offered draft is no longer the unsaved work
    autosave.release();
    await autosave.clear(); // saved: no draft left behind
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

/** The review bar above the image (viewer.html, reviewers only): the newest submitted version by someone else,
 * with the comment and Accept/Reject, on screen at 1280x720 whatever the side panel's scroll (issue 38). */
function renderReviewBar() {
  const bar = byId("review-bar");
  if (!bar) return;
  const l = ed.labels.findLast((v) => v.status === "submitted" && who.canReview && v.author !== who.username);
  bar.hidden = !l;
  if (!l) return;
  bar.dataset.labelId = l.id;
  byId("review-bar-text").textContent = `v${l.version} by ${l.author} awaits your review (${pct(l.changed_share, 2)} changed):`;
  const decide = (decision) => act(`/api/labels/${l.id}/review`, { decision, comment: byId("review-comment").value });
  byId("review-accept").onclick = () => decide("accept");
  byId("review-reject").onclick = () => decide("reject");
}

function renderVersions() {
  renderReviewBar();
  const box = byId("label-versions");
  if (!ed.labels.length) return box.replaceChildren(el("p", { class: "meta" }, "no saved correction yet"));
  box.replaceChildren(...ed.labels.slice().reverse().map((l) => el("div", { class: "label-version", "data-label-id": l.id },
    el("span", { class: `badge ${l.status}` }, l.status),
    ` v${l.version} · ${l.author} · ${pct(l.changed_share, 2)} changed`,
    l.review_comment ? el("span", { class: "meta" }, ` · “${l.review_comment}”`) : null,
    el("button", { type: "button", class: "compare", title: "highlight what this version changed from the prediction (d)",
      onclick: () => window.groundriskViewer.compare.show(l.id) }, "Compare"),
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
  if (key === "escape" && byId("key-help")?.open) return; // Esc closes the key help first (layer_view.js)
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
  else if (key === "enter" && POLYGON_TOOLS.includes(ed.tool)) closePoly();
  else if (key === "escape") { ed.poly = []; drawPoly(); endCut(); }
  else if (key === "n") nextUncertain(e.shiftKey ? -1 : 1);
  else if (key === " ") ed.space = true;
  else return;
  e.preventDefault();
  e.stopImmediatePropagation();
}, { capture: true });
window.addEventListener("keyup", (e) => { if (e.key === " ") ed.space = false; });

addKeyHelp("Mask editor (while open)", [
  ["b x p g w", "brush, eraser, polygon, flood fill, superpixel wand"],
  ["m", "take the model's segment under the click (grown to superpixels when ticked)"],
  ["a", "accept the prediction inside a polygon (click vertices, Enter closes)"],
  ["k", "GrabCut: drag a box; then Shift+drag marks the object, Alt+drag the background"],
  ["n · Shift+N", "next / previous region of the review priority, as the viewer ranks them (else low confidence)"],
  ["0-9 (two digits)", "pick a class by its id (e.g. 1 then 5: person)"], [", .", "previous / next class"],
  ["[ ]", "smaller / larger brush"], ["t", "show the prediction / the correction"],
  ["Enter · Esc", "close / drop the polygon (Esc also ends a GrabCut)"], ["Space + drag", "pan"],
  ["Ctrl+Z · Ctrl+Shift+Z", "undo / redo"], ["Ctrl+S", "save a new label version"],
  ["Home", "fit the image (0 is a class digit here)"]]);

/** Unsaved corrections: leaving the page (next/previous image, a link, reload, closing the tab) asks first. */
function unsaved() {
  return Boolean(ed.map && ed.map.edited > 0);
}
// leaving (or hidden, and perhaps never shown again): every change not stored yet is stored now, the write
// issued within the event (an unloading page may run no later task: an encode or a queued store would be lost)
window.addEventListener("beforeunload", (e) => {
  autosave.flushNow();
  if (!unsaved()) return;
  e.preventDefault();
  e.returnValue = ""; // the browser shows its own "leave page?" prompt
});

document.addEventListener("visibilitychange", () => { if (document.visibilityState === "hidden") autosave.flushNow(); });
window.addEventListener("pagehide", () => autosave.flushNow());
byId("edit-toggle")?.addEventListener("click", toggle);
byId("draft-restore").addEventListener("click", restoreDraft);
byId("draft-discard").addEventListener("click", discardDraft);
byId("undo").addEventListener("click", undo);
byId("redo").addEventListener("click", redo);
byId("save").addEventListener("click", save);
byId("show-toggle").addEventListener("click", toggleShowing);
byId("erase-to").addEventListener("change", (e) => { ed.eraseTo = e.target.value; });
byId("next-uncertain").addEventListener("click", () => nextUncertain(1));
byId("segment-grow").addEventListener("change", (e) => e.target.blur()); // the shortcut keys keep working
byId("edit-opacity").addEventListener("input", (e) => { canvas.style.opacity = e.target.value / 100; });
for (const b of document.querySelectorAll("#editor-tools [data-tool]")) b.addEventListener("click", () => setTool(b.dataset.tool));
canvas.style.opacity = byId("edit-opacity").value / 100;
buildPicker();
refreshUi();
loadLabels().catch(() => {});
if (location.hash === "#edit") toggle(); // opened to correct (a video frame from its timeline)
window.groundriskEditor = { ed, toggle, save, undo, redo, strokeTo, commit, setTool, setClass, nextUncertain, drafts,
  autosave };
