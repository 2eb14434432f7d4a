// Mask correction editor of the viewer ('e'): brush, eraser, polygon, flood fill and superpixel wand over a
// label map; model-assisted tools (take the predicted segment, accept the prediction in a polygon, GrabCut in
// a box seeded by the model's probabilities (grabcut.js), jump to the next review region (review_walk.js));
// per-stroke undo/redo, save as a new label version (409 -> merge onto the newer one), submit and review.
// createEditor(viewer, root, api) builds it over the page's editor parts (_editor.html, _editor_dock.html) on
// the viewer's interface (viewer.js: its zoom/pan, media and risk settings; wheel zooms, right/middle drag or
// space+drag pans) and returns its own (the EditorApi below). A video frame opened from its timeline is a
// media like an image (kind "frame"); "#edit" in the URL starts editing. Unsaved edits are autosaved in the
// browser (drafts.js) and offered back when the editor opens the media again.
import { ApiError } from "../api.js";
import { el } from "../dom.js";
import { pct, rgb, taxonomy } from "../format.js";
import { CanvasView, decodeRgba, paletteU32 } from "./canvas_view.js";
import { History } from "./history.js";
import { LabelMap, UNLABELLED } from "./label_map.js";
import { addKeyHelp } from "../layer_view.js";
import { idCounts, predictedSegment } from "./assist.js";
import { Autosave, carryOver, changedIndices, draftLabels, DraftStore, idbBackend, offerFor } from "./drafts.js";
import { createGrabCut } from "./grabcut.js";
import { createOverlay, setPoints } from "./overlay.js";
import { encodeGrayPng } from "./png.js";
import { createReviewWalk } from "./review_walk.js";
import { capsule, floodFill, polygon, redChannel, superpixelIds } from "./tools.js";

/**
 * What the editor offers the viewer (viewer.js's EditorView), the page and the tests.
 * @typedef {object} EditorApi
 * @property {() => void} toggle open / close the editor ('e')
 * @property {() => boolean} isOpen
 * @property {() => Promise<void>} save a new label version of the map (Ctrl+S)
 * @property {() => void} undo
 * @property {() => void} redo
 * @property {(tool: string) => void} setTool brush, eraser, polygon, fill, wand, segment, accept or grabcut
 * @property {(id: number) => void} setClass
 * @property {(px: number) => void} setSize the brush's diameter (image px)
 * @property {(step: number) => Promise<void>} nextUncertain the next (1) / previous (-1) review region
 * @property {() => string} tool
 * @property {() => number} cls
 * @property {() => number} vertices the open polygon's vertex count
 * @property {(x: number, y: number) => ({id: number, edited: boolean} | null)} classAt the corrected class at a pixel
 * @property {() => Uint8Array | null} labels the corrected map (class ids, row-major; read only), null until loaded
 * @property {() => Uint8Array | null} prediction the model's classes it started from (read only)
 * @property {() => number} edited pixels that differ from the last saved version
 * @property {() => number} undoDepth undoable commands
 * @property {() => ({pixels: number, value: number} | null)} lastChange the last command's size and first new value
 * @property {(x: number, y: number) => void} beginStroke a brush / eraser stroke at an image point (as a press)
 * @property {(x: number, y: number) => number} strokeTo continues it (as a move); returns the paint time (ms)
 * @property {() => void} endStroke commits it as one command (as a release)
 * @property {() => object} stats timings: moveMs, fillMs (lists), loadMs, saveMs, cutMs; flushMs: canvas updates
 * @property {() => void} resetStats empties the moveMs and flushMs lists
 * @property {DraftStore} drafts the browser's store of the unsaved edit
 * @property {Autosave} autosave when the unsaved edit is stored (delay, interval)
 * @property {(fn: () => void) => void} onChange calls `fn` when the editor opens or closes or its tool or class changes
 */

const TOOLS = { b: "brush", x: "eraser", p: "polygon", g: "fill", w: "wand", m: "segment", a: "accept", k: "grabcut" };
const POLYGON_TOOLS = ["polygon", "accept"]; // accept: the polygon's pixels take the model's classes
const byId = (id) => document.getElementById(id);
const when = (t) => new Date(t).toLocaleString();
const versionName = (draft) => (draft.parentVersion ? `v${draft.parentVersion}` : "the prediction");

function message(text, cls = "meta", ...extra) {
  byId("editor-msg").replaceChildren(el("span", { class: cls }, text), ...extra);
}

/** The editor of the media in `root` (#viewer-app) over `viewer` (createViewer's), saving with `api`.
 * @returns {EditorApi} */
export function createEditor(viewer, root, api) {
  const mediaId = root.dataset.mediaId;
  const W = viewer.width;
  const H = viewer.height;
  const { classes } = taxonomy();
  const view = byId("viewport");
  const card = byId("editor-card").dataset;
  /** Who reads the page: which buttons a version gets (the server refuses the rest anyway). */
  const who = { username: card.username, role: card.role, canReview: card.canReview === "true",
    canLabel: card.canLabel === "true" };
  // the user's choices; the document (map, undo history, versions); the gesture under way
  const ed = { on: false, tool: "brush", size: 12, cls: 3, eraseTo: "prediction", showing: "correction" };
  const doc = { loading: null, map: null, history: new History(), view: null, parent: null, head: null, labels: [],
    predictionId: null, draft: null, sp: null, spCounts: null };
  const gesture = { stroke: null, poly: [], space: false };
  const stats = { moveMs: [], fillMs: [] };
  const listeners = [];
  let changeKey = "";

  const canvas = el("canvas", { id: "edit-canvas", class: "layer pixelated", hidden: true });
  const overlay = createOverlay(W, H);
  byId("stage").append(canvas, overlay.svg);
  const grabCut = createGrabCut({ mediaId, W, H, overlay, message, paint: paintCommand,
    replace(cmd) {
      const done = doc.history.done;
      if (done[done.length - 1] === cmd) doc.history.undo(doc.map);
    } });
  const walk = createReviewWalk({ viewer, root, mediaId, W, H, outline: overlay.outline, message,
    predictionId: () => doc.predictionId });

  // ---- UI ---------------------------------------------------------------------------------------------------
  function refreshUi() {
    if (byId("edit-toggle")) byId("edit-toggle").textContent = ed.on ? "Stop editing (e)" : "Edit mask (e)";
    byId("editor-tools").hidden = !ed.on;
    canvas.hidden = !ed.on;
    overlay.svg.toggleAttribute("hidden", !ed.on);
    view.classList.toggle("editing", ed.on);
    for (const b of document.querySelectorAll("#editor-tools [data-tool]")) b.classList.toggle("active", b.dataset.tool === ed.tool);
    for (const b of document.querySelectorAll("#class-picker [data-class]")) b.classList.toggle("active", Number(b.dataset.class) === ed.cls);
    byId("brush-size").textContent = `${ed.size} px`;
    byId("show-toggle").textContent = ed.showing === "correction" ? "showing correction (t)" : "showing prediction (t)";
    byId("edited-count").textContent = doc.map ? `${doc.map.edited.toLocaleString()} px edited` : "";
    byId("undo").disabled = !doc.history.canUndo;
    byId("redo").disabled = !doc.history.canRedo;
    root.dataset.edited = doc.map ? doc.map.edited : 0;
    const key = `${ed.on}/${ed.tool}/${ed.cls}`;
    if (key === changeKey) return;
    changeKey = key;
    for (const fn of listeners) fn();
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
    gesture.poly = [];
    drawPoly();
    grabCut.drop();
    refreshUi();
  }

  // ---- loading ----------------------------------------------------------------------------------------------
  async function idsOf(url) {
    const img = await decodeRgba(url);
    if (img.width !== W || img.height !== H) throw new Error(`${url}: ${img.width}x${img.height}, expected ${W}x${H}`);
    return redChannel(img.data);
  }

  /** The label versions (the newest last, returned); `notify`: the viewer's compare mode re-reads them too. */
  async function loadLabels(notify = true) {
    doc.labels = await api(`/api/media/${mediaId}/labels`);
    renderVersions();
    if (notify) viewer.refreshLabels().catch(() => {});
    return doc.labels.length ? doc.labels[doc.labels.length - 1] : null;
  }

  async function load() {
    await viewer.ready();
    const pred = viewer.media().prediction;
    const t0 = performance.now();
    message("loading the full-resolution prediction…");
    // the model's classes (not the map of record): erase-to-prediction and the assisted tools use them
    const prediction = await idsOf(`/api/media/${mediaId}/data/classes.png?p=${pred.id}&source=prediction`);
    const head = await loadLabels();
    const base = head ? await idsOf(`/api/labels/${head.id}.png`) : prediction;
    doc.map = new LabelMap(W, H, prediction, base);
    doc.predictionId = pred.id;
    doc.head = head;
    doc.parent = head ? `label:${head.id}` : `prediction:${pred.id}`;
    doc.view = new CanvasView(canvas, W, H, paletteU32(classes));
    doc.view.show(doc.map.labels);
    doc.map.listeners.push((indices) => {
      if (ed.showing === "correction") doc.view.update(indices);
      autosave.changed();
      refreshUi();
    });
    message(head ? `editing v${head.version} (${head.status})` : "editing the prediction");
    stats.loadMs = performance.now() - t0;
    await offerDraft();
    root.dataset.editorReady = "true";
  }

  // ---- drafts: the unsaved edit autosaved in the browser, offered back (never applied silently) ------------
  const drafts = new DraftStore(idbBackend(), { username: who.username, mediaId, width: W, height: H,
    encode: encodeGrayPng });
  const draftMeta = () => ({ parentVersion: doc.head ? doc.head.version : null, edited: doc.map.edited });
  const autosave = new Autosave({
    async save({ stale }) {
      if (!unsaved()) return autosave.discard();
      const d = await drafts.save(doc.map.labels, doc.parent, { ...draftMeta(), stale });
      if (d) root.dataset.draftSaved = d.savedAt;
    },
    async discard() {
      await drafts.clear();
      delete root.dataset.draftSaved;
    },
    saveNow() { // page hide: the write is issued before this returns (no encoding, no waiting on a store)
      if (!unsaved()) return autosave.discard();
      return drafts.saveNow(doc.map.labels, doc.parent, draftMeta()).then((d) => { root.dataset.draftSaved = d.savedAt; });
    },
  });

  async function offerDraft() {
    let draft;
    try {
      draft = await drafts.load();
    } catch {
      return; // no browser storage: nothing to offer
    }
    const kind = offerFor(draft, mediaId, doc.parent);
    if (!kind) return;
    autosave.hold(); // the stored draft stays as it is until restored or discarded
    doc.draft = { draft, kind };
    byId("draft-text").textContent = kind === "same"
      ? `Unsaved edits from ${when(draft.savedAt)} (${draft.edited.toLocaleString()} px over ${versionName(draft)}) were kept in this browser.`
      : `Unsaved edits from ${when(draft.savedAt)} are based on an older version (${versionName(draft)}); `
        + `${doc.head ? `v${doc.head.version}` : "the prediction"} is current. Restore them onto it?`;
    byId("draft-restore").textContent = kind === "same" ? `Restore unsaved edits from ${when(draft.savedAt)}`
      : "Restore onto the current version";
    byId("draft-offer").hidden = false;
    root.dataset.draftOffer = kind;
  }

  function closeOffer() {
    doc.draft = null;
    byId("draft-offer").hidden = true;
    delete root.dataset.draftOffer;
  }

  /** The map the draft's parent was (for a draft over an older version), or null when it cannot be had. */
  async function draftParentIds(parent) {
    const [kind, id] = parent.split(":");
    if (kind === "label") return idsOf(`/api/labels/${id}.png`);
    const pred = viewer.media().prediction;
    return pred && String(pred.id) === id ? doc.map.prediction : null;
  }

  /** Restore the offered draft as one undoable command (the editor is then dirty). */
  async function restoreDraft() {
    if (!doc.draft) return;
    const { draft, kind } = doc.draft;
    try {
      const decodePng = async (png) => redChannel((await decodeRgba(new Blob([png], { type: "image/png" }))).data);
      const labels = await draftLabels(draft, decodePng); // raw when stored on page hide
      let target = labels;
      let note = "";
      if (kind === "older") {
        const parentIds = await draftParentIds(draft.parent);
        if (parentIds) target = carryOver(doc.map.labels, labels, parentIds);
        else note = " (its version is gone: the whole draft replaces the map)";
      }
      ensureCorrectionShown();
      doc.map.begin();
      doc.map.paint(changedIndices(doc.map.labels, target), target);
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
    if (!doc.sp) {
      doc.sp = (async () => {
        message("computing superpixels…");
        const img = await decodeRgba(`/api/media/${mediaId}/superpixels.png`);
        message("superpixels ready");
        return superpixelIds(img.data, img.width, img.height, W, H);
      })();
    }
    return doc.sp;
  }

  /** Superpixel ids with their pixel counts (the predicted segment grows to them). */
  async function superpixelsCounted() {
    const ids = await superpixels();
    doc.spCounts ||= idCounts(ids);
    return { ids, counts: doc.spCounts };
  }

  function toggle() {
    if (!who.canLabel) return; // the page offers no editor to this role
    ed.on = !ed.on;
    if (ed.on && !doc.loading) {
      doc.loading = load().catch((err) => {
        doc.loading = null;
        ed.on = false;
        message(err.message, "error");
        refreshUi();
      });
    }
    refreshUi();
  }

  // ---- painting ---------------------------------------------------------------------------------------------
  function valueFor(tool) {
    if (tool !== "eraser") return ed.cls;
    return ed.eraseTo === "prediction" ? "prediction" : UNLABELLED;
  }

  function imagePoint(e) {
    const r = view.getBoundingClientRect();
    return viewer.toImage(e.clientX - r.left, e.clientY - r.top);
  }

  function ensureCorrectionShown() {
    if (ed.showing !== "correction") toggleShowing();
  }

  function beginStroke(x, y) {
    gesture.stroke = { tool: ed.tool, x, y };
    doc.map.begin();
    strokeTo(x, y);
  }

  /** Brush/eraser from the stroke's last point to (x, y); returns the time it took (ms). */
  function strokeTo(x, y) {
    const s = gesture.stroke;
    const t = performance.now();
    doc.map.paint(capsule(s.x, s.y, x, y, ed.size / 2, W, H), valueFor(s.tool));
    s.x = x;
    s.y = y;
    const ms = performance.now() - t;
    stats.moveMs.push(ms);
    return ms;
  }

  function endStroke() {
    if (!gesture.stroke) return;
    gesture.stroke = null;
    commit();
  }

  function commit() {
    doc.history.push(doc.map.end());
    refreshUi();
  }

  /** `indices` take the current class as one command, which is returned. */
  function paintCommand(indices) {
    doc.map.begin();
    doc.map.paint(indices, ed.cls);
    const cmd = doc.map.end();
    doc.history.push(cmd);
    refreshUi();
    return cmd;
  }

  async function regionFill(x, y, tool) {
    const t = performance.now();
    const values = tool === "wand" ? await superpixels() : doc.map.labels;
    doc.map.begin();
    doc.map.paint(floodFill(values, W, H, x, y), ed.cls);
    commit();
    stats.fillMs.push(performance.now() - t);
  }

  /** 'm': the model's connected segment under (x, y), optionally grown to superpixels, takes the current class. */
  async function takeSegment(x, y) {
    const t = performance.now();
    const grow = byId("segment-grow").checked ? await superpixelsCounted() : null;
    doc.map.begin();
    doc.map.paint(predictedSegment(doc.map.prediction, W, H, x, y, grow), ed.cls);
    commit();
    stats.fillMs.push(performance.now() - t);
  }

  function drawPoly(hover) {
    setPoints(overlay.polyline, hover ? [...gesture.poly, hover] : gesture.poly);
  }

  function closePoly() {
    if (gesture.poly.length >= 3) {
      doc.map.begin();
      doc.map.paint(polygon(gesture.poly, W, H), ed.tool === "accept" ? doc.map.prediction : ed.cls);
      commit();
    }
    gesture.poly = [];
    drawPoly();
  }

  function pointerDown(e) {
    if (!ed.on || !doc.map || e.button !== 0 || gesture.space) return; // other buttons / space+drag: the viewer pans
    e.stopPropagation();
    e.preventDefault();
    ensureCorrectionShown();
    const [x, y] = imagePoint(e);
    if (ed.tool === "brush" || ed.tool === "eraser") {
      view.setPointerCapture(e.pointerId);
      beginStroke(x, y);
    } else if (ed.tool === "fill" || ed.tool === "wand") {
      regionFill(x, y, ed.tool);
    } else if (ed.tool === "segment") {
      takeSegment(x, y);
    } else if (ed.tool === "grabcut") {
      grabCut.start(e, x, y, view);
    } else if (POLYGON_TOOLS.includes(ed.tool)) {
      const first = gesture.poly[0];
      const scale = viewer.view().scale;
      if (first && gesture.poly.length >= 3 && Math.hypot(first[0] - x, first[1] - y) * scale < 8) closePoly();
      else gesture.poly.push([x, y]);
      drawPoly();
    }
  }

  function pointerMove(e) {
    if (!ed.on) return;
    const [x, y] = imagePoint(e);
    overlay.cursor.setAttribute("cx", x);
    overlay.cursor.setAttribute("cy", y);
    overlay.cursor.setAttribute("r", ["brush", "eraser"].includes(ed.tool) ? ed.size / 2 : 0);
    if (POLYGON_TOOLS.includes(ed.tool) && gesture.poly.length) drawPoly([x, y]);
    if (grabCut.dragging()) grabCut.move(x, y);
    if (gesture.stroke) strokeTo(x, y);
  }

  // ---- undo, toggle, save, review --------------------------------------------------------------------------
  function undo() {
    endStroke();
    doc.history.undo(doc.map);
    refreshUi();
  }

  function redo() {
    doc.history.redo(doc.map);
    refreshUi();
  }

  function toggleShowing() {
    if (!doc.map) return;
    ed.showing = ed.showing === "correction" ? "prediction" : "correction";
    doc.view.show(ed.showing === "correction" ? doc.map.labels : doc.map.prediction);
    refreshUi();
  }

  async function save() {
    if (!doc.map) return;
    endStroke();
    const t0 = performance.now();
    const png = await encodeGrayPng(W, H, doc.map.labels);
    const body = new FormData();
    body.append("mask", new Blob([png], { type: "image/png" }), "mask.png");
    body.append("parent", doc.parent);
    message("saving…");
    try {
      const label = await api(`/api/media/${mediaId}/labels`, { method: "POST", body });
      doc.head = label;
      doc.parent = `label:${label.id}`;
      doc.map.base = Uint8Array.from(doc.map.labels);
      doc.map.edited = 0;
      if (doc.draft) closeOffer(); // saved over: the offered draft is no longer the unsaved work
      autosave.release();
      await autosave.clear(); // saved: no draft left behind
      await loadLabels();
      message(`saved v${label.version} (${pct(label.changed_share, 2)} changed from the prediction)`, "ok");
      root.dataset.savedLabel = label.id;
      stats.saveMs = performance.now() - t0;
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
    doc.map.rebase(newer);
    doc.history.clear();
    doc.head = latest;
    doc.parent = `label:${latest.id}`;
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

  const mayReview = (l) => l.status === "submitted" && who.canReview && l.author !== who.username;
  const review = (l, decision) => act(`/api/labels/${l.id}/review`, { decision, comment: byId("review-comment").value });

  /** The review bar above the image (viewer.html, reviewers only): the newest submitted version by someone else,
   * with the comment and Accept/Reject, on screen at 1280x720 whatever the side panel's scroll (issue 38). */
  function renderReviewBar() {
    const bar = byId("review-bar");
    if (!bar) return;
    const l = doc.labels.findLast(mayReview);
    bar.hidden = !l;
    if (!l) return;
    bar.dataset.labelId = l.id;
    byId("review-bar-text").textContent = `v${l.version} by ${l.author} awaits your review (${pct(l.changed_share, 2)} changed):`;
    byId("review-accept").onclick = () => review(l, "accept");
    byId("review-reject").onclick = () => review(l, "reject");
  }

  function renderVersions() {
    renderReviewBar();
    const box = byId("label-versions");
    if (!doc.labels.length) return box.replaceChildren(el("p", { class: "meta" }, "no saved correction yet"));
    box.replaceChildren(...doc.labels.slice().reverse().map((l) => el("div", { class: "label-version", "data-label-id": l.id },
      el("span", { class: `badge ${l.status}` }, l.status),
      ` v${l.version} · ${l.author} · ${pct(l.changed_share, 2)} changed`,
      l.review_comment ? el("span", { class: "meta" }, ` · “${l.review_comment}”`) : null,
      el("button", { type: "button", class: "compare", title: "highlight what this version changed from the prediction (d)",
        onclick: () => viewer.compareLabel(l.id) }, "Compare"),
      l.status === "draft" && (l.author === who.username || who.role === "admin") // rejected: save a corrected version
        ? el("button", { type: "button", class: "submit", onclick: () => act(`/api/labels/${l.id}/submit`) }, "Submit") : null,
      mayReview(l) ? [
        el("button", { type: "button", class: "accept", onclick: () => review(l, "accept") }, "Accept"),
        el("button", { type: "button", class: "reject", onclick: () => review(l, "reject") }, "Reject")] : null)));
  }

  // ---- keys -------------------------------------------------------------------------------------------------
  /** Class ids typed as digits: one, or two within 700 ms (1 then 5: class 15). */
  const classDigit = (() => {
    let digits = "";
    let timer = 0;
    return (d) => {
      clearTimeout(timer);
      digits += d;
      const n = Number(digits);
      if (n < classes.length) setClass(n);
      if (digits.length >= 2 || n * 10 >= classes.length) digits = "";
      else timer = setTimeout(() => { digits = ""; }, 700);
    };
  })();

  function keyDown(e) {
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
      setSize(Math.round(ed.size * (key === "]" ? 1.25 : 0.8)) + (key === "]" ? 1 : 0));
    } else if (/^[0-9]$/.test(key)) classDigit(key);
    else if (key === "," || key === ".") setClass((ed.cls + (key === "." ? 1 : classes.length - 1)) % classes.length);
    else if (key === "t") toggleShowing();
    else if (key === "enter" && POLYGON_TOOLS.includes(ed.tool)) closePoly();
    else if (key === "escape") { gesture.poly = []; drawPoly(); grabCut.drop(); }
    else if (key === "n") walk.next(e.shiftKey ? -1 : 1);
    else if (key === " ") gesture.space = true;
    else return;
    e.preventDefault();
    e.stopImmediatePropagation();
  }

  function setSize(px) {
    ed.size = Math.max(1, Math.min(400, px));
    refreshUi();
  }

  /** Unsaved corrections: leaving the page (next/previous image, a link, reload, closing the tab) asks first. */
  function unsaved() {
    return Boolean(doc.map && doc.map.edited > 0);
  }

  // ---- wiring -----------------------------------------------------------------------------------------------
  view.addEventListener("pointerdown", pointerDown, { capture: true });
  view.addEventListener("pointermove", pointerMove);
  view.addEventListener("pointerup", (e) => {
    if (grabCut.dragging()) grabCut.end(...imagePoint(e));
    endStroke();
  });
  view.addEventListener("pointercancel", () => {
    if (grabCut.dragging()) grabCut.drop();
    endStroke();
  });
  view.addEventListener("dblclick", (e) => {
    if (ed.on && POLYGON_TOOLS.includes(ed.tool)) {
      e.stopPropagation();
      gesture.poly.pop(); // the second click of the double click added a duplicate vertex
      closePoly();
    }
  }, { capture: true });
  view.addEventListener("contextmenu", (e) => { if (ed.on) e.preventDefault(); });
  window.addEventListener("keydown", keyDown, { capture: true });
  window.addEventListener("keyup", (e) => { if (e.key === " ") gesture.space = false; });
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
  const clicks = { "edit-toggle": toggle, "draft-restore": restoreDraft, "draft-discard": discardDraft, undo, redo, save,
    "show-toggle": toggleShowing, "next-uncertain": () => walk.next(1) };
  for (const [id, fn] of Object.entries(clicks)) byId(id)?.addEventListener("click", fn);
  byId("erase-to").addEventListener("change", (e) => { ed.eraseTo = e.target.value; });
  byId("segment-grow").addEventListener("change", (e) => e.target.blur()); // the shortcut keys keep working
  byId("edit-opacity").addEventListener("input", (e) => { canvas.style.opacity = e.target.value / 100; });
  for (const b of document.querySelectorAll("#editor-tools [data-tool]")) b.addEventListener("click", () => setTool(b.dataset.tool));
  canvas.style.opacity = byId("edit-opacity").value / 100;
  buildPicker();
  refreshUi();
  loadLabels(false).catch(() => {});
  if (location.hash === "#edit") toggle(); // opened to correct (a video frame from its timeline)

  return {
    toggle, isOpen: () => ed.on, save, undo, redo, setTool, setClass, setSize, nextUncertain: walk.next,
    tool: () => ed.tool,
    cls: () => ed.cls,
    vertices: () => gesture.poly.length,
    classAt(x, y) {
      if (!doc.map) return null;
      const i = y * W + x;
      return { id: doc.map.labels[i], edited: doc.map.labels[i] !== doc.map.prediction[i] };
    },
    labels: () => (doc.map ? doc.map.labels : null),
    prediction: () => (doc.map ? doc.map.prediction : null),
    edited: () => (doc.map ? doc.map.edited : 0),
    undoDepth: () => doc.history.done.length,
    lastChange() {
      const c = doc.history.done[doc.history.done.length - 1];
      return c ? { pixels: c.indices.length, value: c.after[0] } : null;
    },
    beginStroke, strokeTo, endStroke,
    stats: () => ({ ...stats, cutMs: grabCut.stats.cutMs, flushMs: doc.view ? doc.view.flushMs : [] }),
    busy: () => grabCut.busy(),
    resetStats() {
      stats.moveMs = [];
      if (doc.view) doc.view.flushMs = [];
    },
    drafts, autosave,
    onChange(fn) { listeners.push(fn); },
  };
}
