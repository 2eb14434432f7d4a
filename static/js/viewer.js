// The image viewer: image + class/risk/confidence layers, opacity, keyboard toggles, zoom/pan over a preview
// pyramid (full resolution once zoomed in), swipe compare, a label's changes against the prediction (compare.js),
// side by side prediction | label (side_by_side.js), hover readout, share bars, prev/next, table choice.
// createViewer(root, api) builds it over viewer.html's parts and returns its interface (the ViewerApi below):
// the mask editor (editor/editor.js) and the tests drive the viewer through it, and nothing else.
import { bindCompare } from "./compare.js";
import { el } from "./dom.js";
import { bindSideBySide } from "./side_by_side.js";
import { pct, rgb, statusText, tableLabel, taxonomy } from "./format.js";
import { bindKeys, bindLayerRows, bindQuerySelect, bindViewport, LAYERS, loadGrid, readoutGrids, shareRows, swap,
  tablePicker } from "./layer_view.js";
import { imageBox, viewForBox } from "./editor/assist.js";
import { showDomainBanner } from "./domain_banner.js";
import { chooseLevel, MAX_SCALE, Viewport } from "./viewport.js";

/**
 * What the viewer offers the editor, the page's other modules and the tests.
 * @typedef {object} ViewerApi
 * @property {number} width the image's width (px)
 * @property {number} height the image's height (px)
 * @property {() => {scale: number, tx: number, ty: number, minScale: number}} view the zoom and pan now
 * @property {(x: number, y: number) => number[]} toImage a view point (CSS px from the viewport's corner) in image px
 * @property {(x: number, y: number) => number[]} toView an image point in view CSS px
 * @property {(factor: number, cx: number, cy: number) => void} zoomAt zoom by `factor` about a view point
 * @property {(dx: number, dy: number) => void} panBy pan by CSS px
 * @property {() => void} fit fit the whole image
 * @property {(box: number[]) => void} showBox zoom onto an image-px box [x0, y0, x1, y1], centred
 * @property {() => any} media the media JSON shown (null before the first load)
 * @property {() => {table: any, rule: string, buffers: string, source: string}} risk the risk map's settings
 * @property {() => Promise<void>} ready resolves once a finished prediction and its readout grids are loaded
 * @property {() => Promise<void>} refreshLabels re-reads the label versions the compare mode offers
 * @property {(labelId: number) => Promise<void>} compareLabel shows a label version's changes (compare mode)
 * @property {(editor: EditorView) => void} attachEditor the mask editor whose corrections the readout and badge show
 * @property {() => Promise<void>} start loads tables and media, then polls the job
 */

/**
 * What the viewer reads of an attached editor.
 * @typedef {object} EditorView
 * @property {() => boolean} isOpen
 * @property {() => string} tool
 * @property {() => number} cls
 * @property {(x: number, y: number) => ({id: number, edited: boolean} | null)} classAt the corrected class at a pixel
 * @property {(fn: () => void) => void} onChange calls `fn` when the editor opens or closes or its tool or class changes
 */

const TOOL_NAMES = { brush: "Brush", eraser: "Eraser", polygon: "Polygon", fill: "Fill", wand: "Wand",
  segment: "Segment", accept: "Accept prediction", grabcut: "GrabCut" };

/** Previous/next follow the upload order, or (a review walk from the gallery) the most uncertain first, the
 * most doubt about people and vehicles first, or the batch for retraining (people and every class in turn). */
const WALKS = { uncertainty: "review walk: most uncertain first", high_doubt: "review walk: doubt about people first",
  balanced: "review walk: for retraining (people and every class in turn)" };

const byId = (id) => document.getElementById(id);

function withSize(url, level) {
  return level === Infinity ? url : `${url}${url.includes("?") ? "&" : "?"}size=${level}`;
}

function want(img, base, level) {
  const current = Number(img.dataset.level || 0);
  const sameBase = img.dataset.base === base;
  if (sameBase && current >= level) return; // never trade down to a coarser level
  img.dataset.base = base;
  if (!sameBase) img.dataset.level = 0;
  const url = withSize(base, level);
  swap(img, url, { level, loadedUrl: url });
}

/** What scale the prediction ran at (the server's summary of app/ml/scale_policy.py's plan). */
function scaleLine(sc) {
  return el("p", { class: sc.warning ? "warn" : "meta", id: "scale-info" }, sc.summary);
}

/** Which model made which prediction of this image, and which label versions corrected each (issue 38). */
function historyList(history, shownId) {
  if (history.length < 2 && !history.some((h) => h.label_versions.length)) return null;
  return el("ol", { id: "prediction-history", class: "meta", title: "every prediction of this image, oldest first" },
    ...history.map((h) => el("li", { "data-prediction-id": h.id, class: h.id === shownId ? "current" : null },
      `prediction ${h.id} · ${h.model_name ? `${h.model_name} ${h.model_version}` : "model not recorded"}`
      + (h.model_version_id ? ` (model version ${h.model_version_id})` : "") + ` · ${h.status}`
      + (h.label_versions.length ? ` · corrected by label v${h.label_versions.join(", v")}` : "")
      + (h.id === shownId ? " · shown" : ""))));
}

/** The viewer of the media in `root` (#viewer-app: data-media-id, -width, -height, -can-process), its data
 * read with `api` (api.js's). Binds its controls; `start()` loads the data.
 * @param {HTMLElement} root
 * @param {(path: string, init?: object) => Promise<any>} api
 * @returns {ViewerApi}
 */
export function createViewer(root, api) {
  const mediaId = root.dataset.mediaId;
  const W = Number(root.dataset.width);
  const H = Number(root.dataset.height);
  const view = byId("viewport");
  const layersBox = byId("layers");
  const vp = new Viewport(W, H);
  const state = { media: null, tables: [], table: null, rule: "conservative", buffers: "default", source: "record",
    swipe: false, swipeAt: 0.5, grids: {}, shown: {}, riskGridFor: null, gridsFor: null };
  let editor = null;
  let markReady = () => {};
  const readyPromise = new Promise((resolve) => { markReady = () => resolve(undefined); });

  const { classes, levels } = taxonomy();
  const compare = bindCompare({ mediaId, W, H, classes, loadGrid });

  // ---- transform and pyramid levels -----------------------------------------------------------------------
  let upgradeTimer = 0;
  const { render, fit } = bindViewport(vp, W, H, state, {
    // side by side: the prediction's class and level against the label version's; else the compare mode's
    readoutExtra: (x, y, at) => sideBySide.readout(x, y, at, state.table ? state.table.entries.map((t) => t.level) : [])
      || compare.readout(x, y),
    readoutAdjust: editedReadout,
    draw() {
      byId("zoom-level").textContent = `zoom ${(100 * vp.scale).toFixed(0)}%`;
      applySwipe();
      clearTimeout(upgradeTimer);
      upgradeTimer = setTimeout(upgradeLevels, 120);
    },
    onSwipe(at) {
      state.swipeAt = at;
      render();
    },
  });

  const levelFor = () => chooseLevel(state.media.preview_sizes, Math.max(W, H), vp.neededSide(devicePixelRatio));

  const askedOrder = new URLSearchParams(location.search).get("order");
  const walkOrder = askedOrder && Object.hasOwn(WALKS, askedOrder) ? askedOrder : "uploaded";

  /** The query of everything the server's risk map depends on: table version, decision rule, safety buffers. */
  function riskQuery() {
    return `table=${state.table.id}&rule=${state.rule}&buffers=${state.buffers}&source=${state.source}`;
  }

  function layerBase(layer) {
    const p = state.media.prediction;
    const table = layer === "risk" ? `&${riskQuery()}` : layer === "class" ? `&source=${state.source}` : "";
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

  // ---- layers, opacity, swipe -----------------------------------------------------------------------------
  const done = () => state.media && state.media.prediction && state.media.prediction.status === "done";

  function setShown(layer, on) {
    state.shown[layer] = on;
    byId(`toggle-${layer}`).checked = on;
    byId(`layer-${layer}`).hidden = !on || !done();
    upgradeLevels();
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

  // ---- data: media, tables, readout grids, shares, job -----------------------------------------------------
  function renderShares() {
    const box = byId("shares");
    const risk = state.media.risk_rule || state.media.risk; // the shares of the map shown (table + decision rule)
    if (!risk) {
      box.replaceChildren(el("p", { class: "meta" }, "available once the prediction is done"));
      return;
    }
    box.replaceChildren(...shareRows(risk.level_shares),
      el("p", { class: "meta", id: "shares-uncertain",
        title: "pixels the decision rule would raise: not painted or counted as their level, treated as it" },
      `uncertain ${pct(risk.uncertain_share ?? 0, 2)} · level-5 share ${pct(risk.level_shares[5], 2)}`),
      el("p", { class: "meta", id: "shares-people" }, `people class share ${pct(risk.person_share, 2)}`),
      el("p", { class: "meta", id: "shares-rule" }, `levels under ${risk.rule}`),
      risk.buffers ? el("p", { class: "meta", id: "shares-buffers" }, risk.buffers.summary) : null,
      risk.record ? el("p", { class: risk.record.source === "label" ? "ok" : "meta", id: "shares-record" },
        `map: ${risk.record.summary}`) : null);
  }

  function renderJob() {
    const p = state.media.prediction;
    showDomainBanner(p && p.domain);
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
    if (p.scale) rows.push(scaleLine(p.scale));
    if (p.domain) {
      rows.push(el("p", { class: p.domain.in_domain === false ? "warn" : "meta", id: "domain-info" }, p.domain.summary));
    }
    if (root.dataset.canProcess === "true" && !["queued", "running"].includes(p.status)) {
      rows.push(el("button", { type: "button", id: "reprocess", onclick: reprocess,
        title: "a new prediction by the model now active, beside this one; corrections stay" },
      "Re-process with the active model"));
    }
    rows.push(historyList(state.media.history || [], p.id));
    if (state.media.review) rows.push(reviewInfo(state.media.review));
    if (p.timings_ms) {
      rows.push(el("p", { class: "meta" }, Object.entries(p.timings_ms).map(([k, v]) => `${k} ${v} ms`).join(" · ")));
    }
    byId("job").replaceChildren(...rows);
  }

  /** Zoom onto an image-px box, centred. */
  function showBox(box) {
    Object.assign(vp, viewForBox(box, view.clientWidth, view.clientHeight, { maxScale: MAX_SCALE, minScale: vp.minScale }));
    render();
  }

  /** The review priority and a button per region that drives it (zooms the view onto it). */
  function reviewInfo(r) {
    const parts = r.high_share == null ? r.basis
      : `uncertainty ${pct(r.uncertainty, 1)} · level 4-5 ${pct(r.high_share, 1)} · decided by the rule ${pct(r.flip_share, 1)}`
        + (r.high_doubt == null ? "" : ` · doubt about people/vehicles ${pct(r.high_doubt, 2)}`);
    return el("p", { class: "meta", id: "review-info", "data-score": r.score },
      `review priority ${r.score.toFixed(3)} (${parts})`,
      ...r.regions.map((g, i) => el("button", { type: "button", class: "review-region", "data-region": i,
        title: `zoom to the part of the image that carries ${pct(g.share, 0)} of the priority`,
        onclick: () => showBox(imageBox(g, W, H)) }, `region ${i + 1} · ${pct(g.share, 0)}`)));
  }

  async function reprocess() {
    byId("reprocess").disabled = true;
    try {
      await api(`/api/media/${mediaId}/process`, { method: "POST" });
    } catch (err) {
      byId("job").append(el("p", { class: "error", role: "alert" }, err.message));
      return;
    }
    poll();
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
    state.media = await api(`/api/media/${mediaId}?${riskQuery()}&order=${walkOrder}`);
    setNav("prev", state.media.prev_id);
    setNav("next", state.media.next_id);
    renderJob();
    renderShares();
    if (done() && (!wasDone || state.gridsFor !== state.source)) {
      for (const layer of LAYERS) setShown(layer, state.shown[layer]);
      state.gridsFor = state.source;
      state.grids = await readoutGrids((kind) =>
        `/api/media/${mediaId}/data/${kind}.png?size=2048&p=${state.media.prediction.id}&source=${state.source}`);
      root.dataset.ready = "true";
      markReady();
    }
    if (done()) await loadRiskGrid();
    upgradeLevels();
  }

  /** The readout's risk levels as the server draws them (table and decision rule), reloaded when either changes. */
  async function loadRiskGrid() {
    const url = `/api/media/${mediaId}/data/risk.png?size=2048&p=${state.media.prediction.id}&${riskQuery()}`;
    if (state.riskGridFor === url) return;
    state.riskGridFor = url;
    const { riskGrid } = await readoutGrids(() => url, ["risk"]);
    if (state.riskGridFor === url) state.grids = { ...state.grids, riskGrid };
  }

  async function poll() {
    await loadMedia();
    const p = state.media.prediction;
    if (p && ["queued", "running"].includes(p.status)) setTimeout(poll, 800);
  }

  function showTable() {
    byId("table-shown").textContent = `showing ${tableLabel(state.table)}`;
    root.dataset.tableId = state.table.id;
  }

  async function loadTables() {
    Object.assign(state, await tablePicker(async (table) => {
      state.table = table;
      const q = new URLSearchParams(location.search);
      q.set("table", state.table.id);
      history.replaceState(null, "", `?${q}`);
      showTable();
      await loadMedia();
    }));
    showTable();
    bindQuerySelect(state, "rule-select", "rule", ["conservative", "argmax"], loadMedia);
    bindQuerySelect(state, "buffers-select", "buffers", ["default", "none"], loadMedia);
    bindQuerySelect(state, "source-select", "source", ["record", "prediction"], loadMedia);
  }

  /** Show the map of record or the prediction, as if picked in the Map select. */
  function setSource(source) {
    const select = byId("source-select");
    if (select.value === source) return;
    select.value = source;
    select.dispatchEvent(new Event("change"));
  }

  // ---- the mask editor's view (attachEditor) ---------------------------------------------------------------
  const openEditor = () => (editor && editor.isOpen() ? editor : null);

  /** While editing, the readout's class is the editor's corrected one (its label map), marked "edited" where it
   * differs from the model's prediction; a changed class takes the risk table's level. */
  function editedReadout(r) {
    const at = openEditor()?.classAt(r.x, r.y);
    if (!at) return r;
    const { id, edited } = at;
    if (id === r.classId) return edited ? { ...r, edited } : r;
    const cls = classes[id];
    const entry = cls && state.table ? state.table.entries[id] : undefined;
    const level = entry ? entry.level : undefined;
    return { ...r, classId: id, className: cls ? cls.name : "unlabelled", edited,
      level, levelName: level === undefined || !levels[level] ? "–" : levels[level].name };
  }

  /** The on-image badge of the editor's tool and class and the page's `editing` class (zone markers off, the
   * editor's card first), both following the editor. */
  function showEditorBadge() {
    const badge = byId("edit-badge");
    const ed = openEditor();
    root.classList.toggle("editing", Boolean(ed));
    badge.hidden = !ed;
    if (!ed) return;
    const tool = ed.tool(), id = ed.cls();
    if (badge.dataset.tool === tool && badge.dataset.cls === String(id) && badge.childElementCount) return;
    const cls = classes[id];
    badge.dataset.tool = tool;
    badge.dataset.cls = id;
    badge.replaceChildren(el("span", { class: "edit-badge-tool" }, TOOL_NAMES[tool] || tool), "·",
      el("span", { class: "swatch", style: { background: cls ? rgb(cls.color) : "transparent" } }),
      el("span", { class: "edit-badge-class" }, cls ? `${cls.id} ${cls.name}` : String(id)));
  }

  // ---- input ----------------------------------------------------------------------------------------------
  function zoomBy(factor) {
    vp.zoomAt(factor, view.clientWidth / 2, view.clientHeight / 2);
    render();
  }

  /** Side by side shows the prediction's classes alone on the left; leaving it puts the map and layers back. */
  const beforeSide = { source: null, shown: {} };
  const sideBySide = bindSideBySide({
    classes, levels, W, H, loadGrid,
    labels: async () => (compare.state.labels.length ? compare.state.labels : (await compare.refresh(), compare.state.labels)),
    chosen: () => Number(byId("compare-select").value) || null,
    enter() {
      Object.assign(beforeSide, { source: state.source, shown: { ...state.shown } });
      setSource("prediction");
      for (const layer of LAYERS) setShown(layer, layer === "class");
    },
    leave() {
      setSource(beforeSide.source || "record");
      for (const layer of LAYERS) setShown(layer, Boolean(beforeSide.shown[layer]));
    },
    relayout: fit,
  });

  bindKeys("input, select, textarea", state.shown, setShown, {
    s: () => setSwipe(!state.swipe),
    d: () => { compare.toggle(); },
    v: () => { sideBySide.toggle(); },
    0: fit,
    home: fit,
    "+": () => zoomBy(1.25),
    "=": () => zoomBy(1.25),
    "-": () => zoomBy(0.8),
    arrowleft: () => (state.media && state.media.prev_id ? byId("prev").click() : false),
    arrowright: () => (state.media && state.media.next_id ? byId("next").click() : false),
  }, [["s", "swipe compare"], ["0 · Home", "fit the image (in the editor 0 is a class digit: use Home)"],
    ["+ −", "zoom"], ["← →", "previous / next image (asks first if an edit is unsaved)"],
    ["d", "compare a label version with the prediction (changed pixels; the readout says from / to)"],
    ["v", "side by side: the prediction's classes | the label version's, panned and zoomed together"],
    ["z", "landing zones"], ["e", "open / close the mask editor"]]);
  bindLayerRows(state.shown, setShown);
  byId("toggle-swipe").addEventListener("change", (e) => setSwipe(e.target.checked));
  if (walkOrder !== "uploaded") Object.assign(byId("walk-order"), { hidden: false, textContent: WALKS[walkOrder] });

  return {
    width: W,
    height: H,
    view: () => ({ scale: vp.scale, tx: vp.tx, ty: vp.ty, minScale: vp.minScale }),
    toImage: (x, y) => vp.toImage(x, y),
    toView: (x, y) => [x * vp.scale + vp.tx, y * vp.scale + vp.ty],
    zoomAt(factor, cx, cy) {
      vp.zoomAt(factor, cx, cy);
      render();
    },
    panBy(dx, dy) {
      vp.panBy(dx, dy);
      render();
    },
    fit,
    showBox,
    media: () => state.media,
    risk: () => ({ table: state.table, rule: state.rule, buffers: state.buffers, source: state.source }),
    ready: () => readyPromise,
    refreshLabels: () => compare.refresh(),
    compareLabel: (labelId) => compare.show(labelId),
    attachEditor(ed) {
      editor = ed;
      ed.onChange(showEditorBadge);
      showEditorBadge();
    },
    async start() {
      await loadTables();
      fit();
      poll();
      const compareId = Number(new URLSearchParams(location.search).get("compare")); // from the review inbox
      compare.refresh().then(() => (compareId ? compare.show(compareId) : null)).catch(() => {});
    },
  };
}
