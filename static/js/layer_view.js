// Layer view shared by the image viewer (viewer.js) and the video timeline (timeline_page.js): the
// _layer_rows.html toggles and opacity sliders, shortcut keys, wheel zoom / drag pan of #stage in #viewport
// with the hover readout in #readout, readout grids, decode-then-swap of layer images, level share rows,
// the #table-select risk-table picker and the selects kept in the page's query (rule, buffers).
import { api } from "./api.js";
import { el } from "./dom.js";
import { pct, rgb, tableLabel, taxonomy } from "./format.js";
import { formatReadout, readout } from "./readout.js";

export const LAYERS = ["class", "risk", "confidence"];
const LAYER_KEYS = { 1: "class", c: "class", 2: "risk", r: "risk", 3: "confidence", f: "confidence" };
const byId = (id) => document.getElementById(id);

/** `shown[layer]` starts from the layer's checkbox, which then calls `setShown(layer, on)`; opacity follows
 * the layer's slider. */
export function bindLayerRows(shown, setShown) {
  for (const layer of LAYERS) {
    shown[layer] = byId(`toggle-${layer}`).checked;
    byId(`toggle-${layer}`).addEventListener("change", (e) => setShown(layer, e.target.checked));
    const apply = () => { byId(`layer-${layer}`).style.opacity = byId(`opacity-${layer}`).value / 100; };
    byId(`opacity-${layer}`).addEventListener("input", apply);
    apply();
  }
}

/** Keys pressed outside `skip` (a selector) without Ctrl/Meta/Alt: 1/2/3 and c/r/f toggle a layer with
 * `setShown`, `?` shows the page's keys (`help`: [[keys, what], ...] and any section added with
 * addKeyHelp), any other key runs `actions[key]` (lower-case `e.key`); an action returning false leaves the
 * key to the browser. A focused button keeps only Space and Enter (its own activation): after clicking a
 * button, the arrows and letters still work. */
export function bindKeys(skip, shown, setShown, actions, help = []) {
  addKeyHelp("This page", [["1 2 3 · c r f", "show or hide the class, risk and confidence layers"], ...help,
    ["?", "this help (Esc closes it)"]]);
  document.addEventListener("keydown", (e) => {
    if (e.target.closest(skip) || e.ctrlKey || e.metaKey || e.altKey) return;
    if (e.target.closest("button, a[href]") && (e.key === " " || e.key === "Enter")) return;
    const key = e.key.toLowerCase();
    if (key === "?") toggleKeyHelp();
    else if (key === "escape" && byId("key-help")?.open) byId("key-help").close();
    else if (LAYER_KEYS[key]) setShown(LAYER_KEYS[key], !shown[LAYER_KEYS[key]]);
    else if (!actions[key] || actions[key]() === false) return;
    e.preventDefault();
  });
}

const keyHelp = new Map();

/** A titled section of the `?` overlay (the editor adds its keys, which apply while it is open). */
export function addKeyHelp(title, entries) {
  keyHelp.set(title, entries);
}

/** The `?` overlay: a non-modal dialog (the page stays usable: a click outside it goes through and closes it),
 * opened at its top, closed by Esc, `?` or its Close button (issue 38). */
function toggleKeyHelp() {
  let dialog = byId("key-help");
  if (dialog?.open) return dialog.close();
  if (!dialog) {
    dialog = el("dialog", { id: "key-help", class: "key-help", "aria-label": "keyboard shortcuts" });
    document.body.append(dialog);
    document.addEventListener("pointerdown", (e) => { if (dialog.open && !dialog.contains(e.target)) dialog.close(); },
      true);
  }
  dialog.replaceChildren(el("div", { class: "key-help-head" }, el("h2", {}, "Keyboard shortcuts"),
    el("button", { type: "button", id: "key-help-close", onclick: () => dialog.close() }, "Close (Esc)")),
  ...[...keyHelp].map(([title, entries]) => el("section", {}, el("h3", {}, title),
    el("table", {}, entries.map(([keys, what]) => el("tr", {}, el("td", {}, el("kbd", {}, keys)), el("td", {}, what)))))));
  dialog.show();
  dialog.scrollTop = 0;
}

/** #stage holds the W x H image in #viewport, zoomed by the wheel and panned by dragging (`vp`), refitted
 * when the view resizes; #readout shows what `state.grids` and `state.table` say under the pointer. A drag
 * started on #swipe-handle calls `onSwipe(x)` instead (x: 0..1 across the view); `readoutExtra(x, y, r)` adds
 * text to the readout (`r`: the readout's object; the viewer's compare and side-by-side modes); `readoutAdjust(r)`
 * may replace the readout's object before it is written (the mask editor's corrected class). Returns
 * {render, fit}: render() applies `vp` to #stage, then calls `draw()`, once per animation frame. */
export function bindViewport(vp, W, H, state, { draw = () => {}, onSwipe, readoutExtra, readoutAdjust } = {}) {
  const { classes, levels } = taxonomy();
  const view = byId("viewport");
  const stage = byId("stage");
  let raf = 0;
  const render = () => {
    if (raf) return;
    raf = requestAnimationFrame(() => {
      raf = 0;
      stage.style.transform = vp.transform();
      draw();
    });
  };
  const fit = () => {
    vp.fit(view.clientWidth, view.clientHeight);
    render();
  };
  view.addEventListener("wheel", (e) => {
    e.preventDefault();
    const r = view.getBoundingClientRect();
    vp.zoomAt(Math.exp(-e.deltaY * 0.0015), e.clientX - r.left, e.clientY - r.top);
    render();
  }, { passive: false });
  let drag = null;
  view.addEventListener("pointerdown", (e) => {
    view.setPointerCapture(e.pointerId);
    drag = { x: e.clientX, y: e.clientY, swipe: e.target.id === "swipe-handle" };
  });
  view.addEventListener("pointermove", (e) => {
    const r = view.getBoundingClientRect();
    if (drag && drag.swipe) {
      onSwipe(Math.min(1, Math.max(0, (e.clientX - r.left) / view.clientWidth)));
    } else if (drag) {
      vp.panBy(e.clientX - drag.x, e.clientY - drag.y);
      drag.x = e.clientX;
      drag.y = e.clientY;
      render();
    }
    const [x, y] = vp.toImage(e.clientX - r.left, e.clientY - r.top);
    let at = readout({ ...state.grids, tableLevels: state.table
      ? state.table.entries.map((t) => t.level) : [], classes, levels }, x, y, W, H);
    if (at && readoutAdjust) at = readoutAdjust(at);
    byId("readout").textContent = formatReadout(at) + (readoutExtra ? readoutExtra(x, y, at) : "");
  });
  view.addEventListener("pointerup", () => { drag = null; });
  view.addEventListener("pointerleave", () => { byId("readout").textContent = ""; });
  stage.style.width = `${W}px`;
  stage.style.height = `${H}px`;
  new ResizeObserver(fit).observe(view);
  return { render, fit };
}

/** `url`'s PNG as ImageData (its raw values: no colour conversion, no premultiplied alpha); null on an error. */
export async function loadGrid(url) {
  const res = await fetch(url);
  if (!res.ok) return null;
  const bitmap = await createImageBitmap(await res.blob(), { colorSpaceConversion: "none", premultiplyAlpha: "none" });
  const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
  const ctx = canvas.getContext("2d", { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  return ctx.getImageData(0, 0, bitmap.width, bitmap.height);
}

const GRID_NAMES = { classes: "classGrid", confidence: "confGrid", risk: "riskGrid" };

/** The readout's grids as ImageData (null where missing) from `url(kind)` for each of `kinds`:
 * {classGrid, confGrid} by default, riskGrid for "risk" (levels as the server draws them). */
export async function readoutGrids(url, kinds = ["classes", "confidence"]) {
  const grids = await Promise.all(kinds.map((k) => loadGrid(url(k))));
  return Object.fromEntries(kinds.map((k, i) => [GRID_NAMES[k], grids[i]]));
}

/** Decode `url` off-screen, then swap it into `img` and copy `data` into its dataset (no flash of an empty
 * layer); a later swap into the same `img` wins. */
export async function swap(img, url, data = {}) {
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
  Object.assign(img.dataset, data);
}

/** One share bar row per risk level of `shares` (indexed by level). */
export function shareRows(shares) {
  return taxonomy().levels.map((lv) => el("div", { class: "share-row", title: lv.definition },
    el("span", { class: "share-label" }, `${lv.level} ${lv.name}`),
    el("span", { class: "share-track" }, el("span", { class: "share-fill",
      style: { width: pct(shares[lv.level], 3), background: rgb(lv.color) } })),
    el("span", { class: "share-value" }, pct(shares[lv.level]))));
}

/** A select whose value is a query parameter of the page and `state[name]`: `other` where the query names it,
 * else `fallback`; a change sets both and awaits `onChange()` (the page draws again under the new value). */
export function bindQuerySelect(state, id, name, [fallback, other], onChange) {
  const select = byId(id);
  select.value = new URLSearchParams(location.search).get(name) === other ? other : fallback;
  state[name] = select.value;
  select.addEventListener("change", async () => {
    state[name] = select.value;
    const q = new URLSearchParams(location.search);
    q.set(name, state[name]);
    history.replaceState(null, "", `?${q}`);
    await onChange();
  });
}

/** Fill #table-select with the risk tables, choosing ?table= or the default; `onChange(table)` on another
 * choice. Returns {tables, table}. */
export async function tablePicker(onChange) {
  const tables = await api("/api/risk-tables");
  const wanted = Number(new URLSearchParams(location.search).get("table"));
  const table = tables.find((t) => t.id === wanted) || tables.find((t) => t.is_default);
  const select = byId("table-select");
  select.replaceChildren(...tables.map((t) => el("option", { value: t.id, selected: t.id === table.id },
    tableLabel(t))));
  select.addEventListener("change", () => onChange(tables.find((t) => t.id === Number(select.value))));
  return { tables, table };
}
