// Side by side (issue 18, 'v'): the reviewer's "prediction | label" view. The viewport keeps the left half and
// shows the model's prediction (its class layer, source=prediction); a twin pane on the right shows the same
// region of the image under a label version's classes (GET /api/labels/{id}.png, SDD ids coloured here with the
// page's class colours, 255 = unlabelled left clear). The twin copies the left stage's transform and image
// level, so panning and zooming on the left moves both; the twin takes no input. The version is the one chosen
// in the Compare row. The hover readout on the left says, for each layer, what the prediction has there and
// what the label version makes of it (class and risk level: "from → to"). `colourIds` and `formatSide` are pure
// (no DOM).
import { el } from "./dom.js";
import { sample } from "./readout.js";

/** RGBA bytes of an id grid's RGBA `data` (class id in R) in the classes' colours; unknown ids stay clear. */
export function colourIds(data, classes) {
  const out = new Uint8ClampedArray(data.length);
  for (let i = 0; i < data.length; i += 4) {
    const c = classes[data[i]];
    if (!c) continue;
    out[i] = c.color[0];
    out[i + 1] = c.color[1];
    out[i + 2] = c.color[2];
    out[i + 3] = 255;
  }
  return out;
}

const classText = (classes, id) => (classes[id] ? `${id} ${classes[id].name}` : "unlabelled");

/** The side-by-side readout's text at a point: the prediction's readout `r` (class, level) against the label
 * version's class id `after` there, whose level is the risk table's (`tableLevels`); "from → to" per layer, or
 * "same" where the label kept it. An unlabelled pixel of the label leaves the prediction in place. */
export function formatSide(r, after, version, { classes, levels, tableLevels }) {
  if (!r || after === undefined) return "";
  if (!classes[after]) return ` · v${version}: unlabelled (the prediction stays)`;
  const level = tableLevels[after];
  const levelText = (lv) => (lv === undefined || !levels[lv] ? "–" : `${lv} ${levels[lv].name}`);
  const cls = after === r.classId ? `class same (${classText(classes, after)})`
    : `class ${classText(classes, r.classId)} → ${classText(classes, after)}`;
  const risk = level === r.level && !r.uncertain ? `risk same (${levelText(level)})`
    : `risk ${r.uncertain ? `uncertain, as ${levelText(r.level)}` : levelText(r.level)} → ${levelText(level)}`;
  return ` · prediction → v${version}: ${cls} · ${risk}`;
}

/** Wire the twin pane next to #viewport. `enter()` / `leave()` switch the left pane to the prediction's classes
 * and back, `relayout()` fits the image again once the panes changed size, `labels()` lists the media's label
 * versions and `chosen()` is the id picked in the Compare row. Returns {toggle, on, off, readout, state}:
 * `readout(x, y, r, tableLevels)` is the readout's text at image point (x, y) of a W x H image while the twin
 * is shown ("" otherwise; `r`: the left pane's readout, the prediction's). */
export function bindSideBySide({ classes, levels, W, H, loadGrid, labels, chosen, enter, leave, relayout }) {
  const byId = (id) => document.getElementById(id);
  const view = byId("viewport");
  const stage = byId("stage");
  const image = byId("layer-image");
  const twinImage = el("img", { id: "twin-image", class: "layer", alt: "", draggable: "false" });
  const canvas = el("canvas", { id: "twin-label", class: "layer pixelated" });
  const twinStage = el("div", { class: "stage", id: "twin-stage" }, twinImage, canvas);
  const caption = el("div", { class: "pane-caption", id: "twin-caption" });
  const leftCaption = el("div", { class: "pane-caption", id: "left-caption", hidden: true }, "model's prediction");
  const twin = el("div", { class: "viewport twin", id: "twin", hidden: true, "aria-label":
    "the chosen label version's classes over the same part of the image" }, twinStage, caption);
  view.after(twin);
  view.append(leftCaption);
  const st = { on: false, labelId: null, loading: 0, grid: null, version: null };

  const mirror = () => {
    twinStage.style.cssText = stage.style.cssText;
    canvas.style.opacity = byId("opacity-class") ? byId("opacity-class").value / 100 : 1;
    if (twinImage.src !== image.src) twinImage.src = image.src;
  };
  const watch = new MutationObserver(() => { if (st.on) mirror(); });
  watch.observe(stage, { attributes: true, attributeFilter: ["style"] });
  watch.observe(image, { attributes: true, attributeFilter: ["src"] });
  byId("opacity-class")?.addEventListener("input", () => { if (st.on) mirror(); });

  async function show(labelId) {
    const label = (await labels()).find((l) => l.id === labelId);
    if (!label) return;
    const ticket = ++st.loading;
    st.grid = null;
    caption.textContent = `loading v${label.version}…`;
    const grid = await loadGrid(`/api/labels/${labelId}.png`);
    if (ticket !== st.loading || !st.on) return;
    if (!grid) {
      caption.textContent = `v${label.version} could not be read`;
      return;
    }
    canvas.width = grid.width;
    canvas.height = grid.height;
    canvas.getContext("2d").putImageData(new ImageData(colourIds(grid.data, classes), grid.width, grid.height), 0, 0);
    st.labelId = labelId;
    st.grid = grid;
    st.version = label.version;
    caption.textContent = `label v${label.version} ${label.status} · ${label.author}`;
    twin.dataset.labelId = labelId;
  }

  async function on() {
    const id = chosen();
    if (!id) return;
    st.on = true;
    byId("toggle-side").checked = true;
    twin.hidden = false;
    leftCaption.hidden = false;
    view.closest(".viewer-body").classList.add("side-by-side");
    enter();
    relayout();
    mirror();
    await show(id);
  }

  function off() {
    if (!st.on) return;
    st.on = false;
    st.loading++;
    byId("toggle-side").checked = false;
    twin.hidden = true;
    leftCaption.hidden = true;
    delete twin.dataset.labelId;
    view.closest(".viewer-body").classList.remove("side-by-side");
    leave();
    relayout();
  }

  const toggle = () => (st.on ? off() : on());
  const readout = (x, y, r, tableLevels) => (st.on && st.grid && r && x >= 0 && y >= 0 && x < W && y < H
    ? formatSide(r, sample(st.grid, x, y, W, H), st.version, { classes, levels, tableLevels }) : "");
  byId("toggle-side").addEventListener("change", (e) => (e.target.checked ? on() : off()));
  byId("compare-select").addEventListener("change", () => { if (st.on) show(chosen()); });
  return { toggle, on, off, readout, state: st };
}
