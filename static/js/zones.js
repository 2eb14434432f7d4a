// Viewer landing zones: fetch /api/media/{id}/landing-zones for the chosen k / radius / buffers / table,
// draw ranked markers on the stage (SVG in image pixels, so they pan and zoom with the image), list them
// with their reasons (hover or click a marker or a list entry), and show the ground scale used with every
// metric figure.
import { api } from "./api.js";
import { el } from "./dom.js";

const SVG = "http://www.w3.org/2000/svg";
const byId = (id) => document.getElementById(id);

/** "1.2 m @ 0.75 cm/px (flight)" or "16 px (no ground scale)": metres always with the scale used. */
export function metric(px, m, scale) {
  if (m === null || m === undefined || !scale) return `${Number(px).toFixed(0)} px (no ground scale)`;
  return `${Number(m).toFixed(2)} m (${Number(px).toFixed(0)} px) @ ${scale.label}`;
}

export function reasonText(r, scale) {
  if (r.kind === "hazard") return `nearest ${r.name} (level ${r.level}): ${metric(r.distance_px, r.distance_m, scale)}`;
  if (r.kind === "mean_risk") return `mean risk level ${r.value}`;
  if (r.kind === "uncertain_share") return `uncertain pixels ${(100 * r.value).toFixed(1)}%`;
  return JSON.stringify(r);
}

/** The zones card and the markers on #stage of the media in `app` (#viewer-app), loaded once it is ready and
 * again when the table, a setting or the risk map changes. */
export function bindZones(app) {
  const stage = byId("stage");
  const W = Number(app.dataset.width);
  const H = Number(app.dataset.height);
  const state = { zones: [], info: null, selected: 0, timer: 0, seq: 0 };
  const svg = document.createElementNS(SVG, "svg");
  svg.setAttribute("id", "zones-layer");
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.setAttribute("class", "layer zones-layer");
  stage.append(svg);

  function query() {
    const q = new URLSearchParams();
    q.set("max_level", byId("zones-k").value);
    q.set("top_n", byId("zones-top").value || "5");
    const unit = byId("zones-unit").value;
    const radius = byId("zones-radius").value;
    if (radius !== "") q.set(unit === "m" ? "radius_m" : "radius_px", radius);
    for (const lv of [3, 4, 5]) {
      const v = byId(`zones-buffer-${lv}`).value;
      if (v !== "") q.set(`buffer_${lv}`, v);
    }
    if (app.dataset.tableId) q.set("table", app.dataset.tableId);
    for (const [id, name] of [["rule-select", "rule"], ["buffers-select", "buffers"], ["source-select", "source"]]) {
      const select = byId(id);
      if (select) q.set(name, select.value);
    }
    return q;
  }

  function select(i) {
    state.selected = i;
    for (const g of svg.querySelectorAll("g.zone")) g.classList.toggle("selected", Number(g.dataset.rank) === i + 1);
    for (const li of byId("zones-list").children) li.classList.toggle("selected", Number(li.dataset.rank) === i + 1);
  }

  function draw() {
    const scale = state.info ? state.info.scale : null;
    svg.replaceChildren();
    svg.style.display = byId("zones-show").checked ? "" : "none";
    const font = Math.max(12, Math.max(W, H) / 60);
    state.zones.forEach((z, i) => {
      const g = document.createElementNS(SVG, "g");
      g.setAttribute("class", "zone");
      g.dataset.rank = i + 1;
      const title = document.createElementNS(SVG, "title");
      title.textContent = `#${i + 1} score ${z.score.toFixed(3)}, radius ${metric(z.radius_px, z.radius_m, scale)}\n`
        + z.reasons.map((r) => reasonText(r, scale)).join("\n");
      const c = document.createElementNS(SVG, "circle");
      c.setAttribute("cx", z.x + 0.5);
      c.setAttribute("cy", z.y + 0.5);
      c.setAttribute("r", Math.max(z.radius_px, 2));
      const t = document.createElementNS(SVG, "text");
      t.setAttribute("x", z.x + 0.5 + Math.max(z.radius_px, 2) * 0.75);
      t.setAttribute("y", z.y + 0.5 - Math.max(z.radius_px, 2) * 0.75);
      t.setAttribute("font-size", font);
      t.textContent = String(i + 1);
      g.append(title, c, t);
      g.addEventListener("pointerdown", () => select(i));
      g.addEventListener("pointerenter", () => select(i));
      svg.append(g);
    });
    const list = state.zones.map((z, i) => el("li", { "data-rank": i + 1, tabindex: 0, onclick: () => select(i),
      onmouseenter: () => select(i) },
    el("strong", {}, `#${i + 1}`), ` (${z.x}, ${z.y}) score ${z.score.toFixed(3)} · radius ${metric(z.radius_px, z.radius_m, scale)}`,
    el("ul", { class: "zone-reasons" }, z.reasons.map((r) => el("li", {}, reasonText(r, scale))))));
    const why = state.info && state.info.no_zone_reason;
    byId("zones-list").replaceChildren(...(list.length ? list
      : [el("li", { class: "meta zones-empty", id: "zones-empty" }, `No zone fits: ${why || "these settings rule every place out"}.`)]));
    select(Math.min(state.selected, Math.max(0, state.zones.length - 1)));
  }

  function showScale() {
    const info = state.info;
    if (!info) return;
    const scale = info.scale;
    const buffers = Object.entries(info.buffers_px).map(([lv, px]) =>
      `≥${lv}: ${metric(px, info.buffers_m ? info.buffers_m[lv] : null, scale)}`).join(", ");
    byId("zones-scale").textContent = `scale: ${scale ? scale.label : "none (pixels only)"} · radius `
      + `${metric(info.radius_px, info.radius_m, scale)} · clearance ${buffers || "none"} (${info.buffers_source})`
      + (info.max_doubt != null ? ` · doubt at most ${info.max_doubt}` : "");
    byId("zones-scale").title = info.score || "";
  }

  async function load() {
    if (app.dataset.ready !== "true") return;
    const seq = ++state.seq;
    try {
      const body = await api(`/api/media/${app.dataset.mediaId}/landing-zones?${query()}`);
      if (seq !== state.seq) return;
      state.zones = body.landing_zones;
      state.info = body.landing_zone_search;
      byId("zones-error").textContent = "";
      app.dataset.zonesReady = "true";
      app.dataset.zoneCount = String(state.zones.length);
    } catch (err) {
      if (seq !== state.seq) return;
      state.zones = [];
      byId("zones-error").textContent = err.message;
      app.dataset.zonesReady = "error";
    }
    showScale();
    draw();
  }

  function later() {
    clearTimeout(state.timer);
    state.timer = setTimeout(load, 250);
  }

  for (const id of ["zones-k", "zones-unit", "zones-radius", "zones-top", "zones-buffer-3", "zones-buffer-4", "zones-buffer-5"]) {
    byId(id).addEventListener(id.startsWith("zones-k") || id === "zones-unit" ? "change" : "input", later);
  }
  byId("zones-show").addEventListener("change", draw);
  byId("rule-select")?.addEventListener("change", later);
  byId("buffers-select")?.addEventListener("change", later);
  byId("source-select")?.addEventListener("change", later);
  document.addEventListener("keydown", (e) => {
    if (e.target.closest("input, select, textarea") || e.ctrlKey || e.metaKey || e.altKey) return;
    if (e.key.toLowerCase() !== "z") return;
    byId("zones-show").checked = !byId("zones-show").checked;
    draw();
    e.preventDefault();
  });
  new MutationObserver(later).observe(app, { attributes: true, attributeFilter: ["data-ready", "data-table-id"] });
  load();
}
