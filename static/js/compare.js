// Reviewer compare (issue 18): the viewer's Compare mode ('d', or ?compare=<label id> from the review inbox)
// lays a label's changes against the prediction it corrects (GET /api/labels/{id}/diff.png: transparent where
// they agree, else R = predicted class, G = label class, B = A = 255), drawn in HIGHLIGHT (magenta: no risk
// level's colour), over the image inside the zoomed/panned stage, tells the changed share and pixel count, and adds "prediction → label" classes to the hover readout.
// The pure helpers (diffAt, countChanged, formatDiff) have no DOM; the module imports none that needs one.
import { api } from "./api.js";
import { el } from "./dom.js";
import { pct } from "./format.js";

/** {before, after} class ids at image point (x, y) of a W x H diff grid (full resolution), or null where the
 * label agrees with the prediction / outside the image. */
export function diffAt(grid, x, y, W, H) {
  if (!grid || x < 0 || y < 0 || x >= W || y >= H) return null;
  const px = Math.min(grid.width - 1, Math.floor((x * grid.width) / W));
  const py = Math.min(grid.height - 1, Math.floor((y * grid.height) / H));
  const o = (py * grid.width + px) * 4;
  return grid.data[o + 3] ? { before: grid.data[o], after: grid.data[o + 1] } : null;
}

/** Changed pixels of a diff grid's RGBA data (its opaque ones). */
export function countChanged(data) {
  let n = 0;
  for (let i = 3; i < data.length; i += 4) n += data[i] !== 0;
  return n;
}

/** The colour of a changed pixel: magenta, which no risk level uses (level 0 is blue, the raw diff's colour). */
export const HIGHLIGHT = [255, 0, 255];

/** The diff grid's RGBA ``data`` repainted for display: every changed (opaque) pixel HIGHLIGHT, the rest clear. */
export function highlightPixels(data) {
  const out = new Uint8ClampedArray(data.length);
  for (let i = 0; i < data.length; i += 4) {
    if (!data[i + 3]) continue;
    [out[i], out[i + 1], out[i + 2], out[i + 3]] = [...HIGHLIGHT, 255];
  }
  return out;
}

/** An object URL of the grid drawn with highlightPixels (the <img> the stage zooms and pans). */
async function highlightUrl(grid) {
  const canvas = document.createElement("canvas");
  Object.assign(canvas, { width: grid.width, height: grid.height });
  canvas.getContext("2d").putImageData(new ImageData(highlightPixels(grid.data), grid.width, grid.height), 0, 0);
  const blob = await new Promise((resolve) => canvas.toBlob(resolve, "image/png"));
  return URL.createObjectURL(blob);
}

const className = (classes, id) => (classes[id] ? `${id} ${classes[id].name}` : "unlabelled");

/** The readout's compare text at a point: "changed: <prediction class> → <label class>" or "unchanged". */
export function formatDiff(d, classes) {
  return d ? ` · changed: ${className(classes, d.before)} → ${className(classes, d.after)}` : " · unchanged";
}

/** Wire the compare controls of viewer.html (#compare-row) to an <img> laid in #stage (`loadGrid(url)`: the
 * PNG's raw RGBA, layer_view.js's); returns {toggle, show(labelId), off, readout(x, y), refresh}. */
export function bindCompare({ mediaId, W, H, classes, loadGrid }) {
  const byId = (id) => document.getElementById(id);
  const app = byId("viewer-app");
  const img = el("img", { id: "layer-diff", class: "layer pixelated diff-layer", alt: "", hidden: true, draggable: "false" });
  byId("layers").after(img);
  const st = { on: false, labelId: null, grid: null, labels: [], loading: 0 };
  const select = byId("compare-select");

  async function refresh() {
    st.labels = await api(`/api/media/${mediaId}/labels`);
    byId("compare-row").hidden = !st.labels.length;
    const wanted = st.labelId ?? (st.labels.findLast((l) => l.status === "submitted") || st.labels[st.labels.length - 1])?.id;
    select.replaceChildren(...st.labels.slice().reverse().map((l) => el("option", { value: l.id, selected: l.id === wanted },
      `v${l.version} ${l.status} · ${l.author}`)));
  }

  async function show(labelId) {
    const label = st.labels.find((l) => l.id === labelId) || (await refresh(), st.labels.find((l) => l.id === labelId));
    if (!label) return;
    st.on = true;
    st.labelId = labelId;
    select.value = String(labelId);
    byId("toggle-compare").checked = true;
    const ticket = ++st.loading;
    const url = `/api/labels/${labelId}/diff.png`;
    byId("compare-info").textContent = "loading the changes…";
    const grid = await loadGrid(url);
    if (ticket !== st.loading) return;
    st.grid = grid;
    const shown = grid ? await highlightUrl(grid) : url;
    if (ticket !== st.loading) return;
    if (img.src.startsWith("blob:")) URL.revokeObjectURL(img.src);
    img.src = shown;
    await img.decode().catch(() => {});
    img.hidden = !st.on;
    const n = grid ? countChanged(grid.data) : 0;
    byId("compare-info").replaceChildren(
      el("span", { id: "compare-share" }, `v${label.version} by ${label.author}: ${pct(label.changed_share, 2)} changed`),
      ` (${n.toLocaleString()} of ${(W * H).toLocaleString()} px, highlighted) · `,
      el("span", { class: `badge ${label.status}` }, label.status));
    app.dataset.compareLabel = labelId;
    app.dataset.compareChanged = n;
  }

  function off() {
    st.on = false;
    st.loading++;
    img.hidden = true;
    byId("toggle-compare").checked = false;
    byId("compare-info").textContent = "";
    delete app.dataset.compareLabel;
  }

  async function toggle() {
    if (st.on) return off();
    if (!st.labels.length) await refresh();
    const id = Number(select.value);
    if (id) await show(id);
  }

  byId("toggle-compare").addEventListener("change", (e) => (e.target.checked ? toggle() : off()));
  select.addEventListener("change", () => { if (st.on) show(Number(select.value)); });
  const readout = (x, y) => (st.on && st.grid ? formatDiff(diffAt(st.grid, x, y, W, H), classes) : "");
  return { toggle, show, off, readout, refresh, state: st };
}
