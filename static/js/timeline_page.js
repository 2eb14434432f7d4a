// Video timeline page: per-frame stacked risk-level shares as an SVG plot over time (click to jump), the
// current frame with the image viewer's class/risk/confidence layers (zoom/pan, opacity, hover readout),
// play/step, raw vs remembered risk, reprocess with other sampling/memory options, the annotated video;
// every sampled frame is a media (kind "frame"): its image, layers and readout data are the media endpoints,
// "Correct this frame" ('e') opens it in the viewer's mask editor; "Carry this correction to
// neighbouring frames" warps a corrected frame's label onto its aligned neighbours as drafts (per-neighbour result
// shown, carried drafts marked in the corrections list); ?t=SECONDS starts there.
import { api } from "./api.js";
import { el } from "./dom.js";
import { showDomainBanner } from "./domain_banner.js";
import { rgb, tableLabel, taxonomy } from "./format.js";
import { bindKeys, bindLayerRows, bindQuerySelect, bindViewport, LAYERS, readoutGrids, shareRows, swap,
  tablePicker } from "./layer_view.js";
import { clampPosition, nearestFrame, span, stackedAreas, timeToX, xToTime } from "./timeline_logic.js";
import { chooseLevel, Viewport } from "./viewport.js";

const byId = (id) => document.getElementById(id);
const PLOT_W = 1000;
const PLOT_H = 160;
const SVG = "http://www.w3.org/2000/svg";
const svg = (tag, attrs = {}) => {
  const node = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  return node;
};

/** The rules the frames' raw shares are under, in words ("conservative v2", or "… · argmax (no probabilities
 * stored) for 3 frames" where some stored none). */
function rulesOf(frames) {
  const counts = new Map();
  for (const f of frames) counts.set(f.shares_rule, (counts.get(f.shares_rule) || 0) + 1);
  return [...counts].map(([rule, n]) => (counts.size > 1 ? `${rule} for ${n} frames` : rule)).join(" · ");
}

const carriedNote = (c) => (c.propagated_from ? ` · carried from t = ${c.propagated_from.from_t_s.toFixed(2)} s` : "");

/** The timeline page (#timeline-app): binds its controls, then loads the risk tables and the run's frames. */
export async function startTimeline() {
  const app = document.getElementById("timeline-app");
  const mediaId = app.dataset.mediaId;
  const W = Number(app.dataset.width);
  const H = Number(app.dataset.height);
  const duration = Number(app.dataset.duration);
  const { levels } = taxonomy();
  const plot = byId("plot");
  const vp = new Viewport(W, H);
  const query = new URLSearchParams(location.search);
  const state = { tl: null, frames: [], pos: -1, level: 0, mode: "raw", tables: [], table: null, shown: {}, grids: {},
    playing: false, pollTimer: 0, startT: query.get("t"),
    rule: "conservative", buffers: "default" }; // rule and buffers: the page's query (bindQuerySelect)
  /** The query of everything a frame's risk map depends on (the viewer's selectors): table, rule, buffers. */
  const riskQuery = () => `table=${state.table.id}&rule=${state.rule}&buffers=${state.buffers}`;

  const current = () => state.frames[state.pos];
  const active = () => state.tl && state.tl.run && ["queued", "running", "cancelling"].includes(state.tl.run.status);
  const hasMemory = () => state.frames.some((f) => f.remembered_shares);

  // ---- viewport (same model as the image viewer) -------------------------------------------------------------
  let upgradeTimer = 0;
  const { fit } = bindViewport(vp, W, H, state, {
    draw() {  // zoomed in past the shown preview: show the current frame again at the sharper level
      clearTimeout(upgradeTimer);
      upgradeTimer = setTimeout(() => {
        const sharper = state.frames.length && !state.playing && levelFor(current()) > state.level;
        if (sharper) showFrame(state.pos, { grids: false });
      }, 120);
    },
  });

  function levelFor(frame) {
    return chooseLevel(frame.preview_sizes, Math.max(W, H), vp.neededSide(devicePixelRatio));
  }

  // the frame media's layers as this run predicted them (p: this run's prediction, so a reprocess changes the URL)
  function layerUrl(frame, layer, size) {
    const q = [size, `p=${frame.frame_prediction_id}`];
    if (layer === "risk" && state.mode === "remembered" && frame.remembered_shares) {
      return `/api/media/${frame.media_id}/layers/remembered.png?${q.filter(Boolean).join("&")}`;
    }
    q.push("source=prediction");
    if (layer === "risk") q.push(riskQuery());
    return `/api/media/${frame.media_id}/layers/${layer}.png?${q.filter(Boolean).join("&")}`;
  }

  async function showFrame(pos, { grids = true } = {}) {
    if (!state.frames.length) return;
    state.pos = clampPosition(pos, state.frames.length);
    const f = current();
    app.dataset.position = state.pos;
    app.dataset.frameId = f.id;
    app.dataset.frameMediaId = f.media_id;
    state.level = levelFor(f);
    const size = state.level === Infinity ? "" : `size=${state.level}`;
    const loads = [swap(byId("layer-image"), `/api/media/${f.media_id}/image${size ? `?${size}` : ""}`)];
    for (const layer of LAYERS) {
      const img = byId(`layer-${layer}`);
      img.hidden = !state.shown[layer];
      if (state.shown[layer]) loads.push(swap(img, layerUrl(f, layer, size)));
    }
    renderFix();
    renderShares();
    drawCursor();
    await Promise.all(loads);
    if (grids && !state.playing) loadGrids(f);
  }

  // the readout's classes, confidence and risk levels as the server draws the frame's map (table, rule, buffers)
  async function loadGrids(frame) {
    const grids = await readoutGrids((kind) => `/api/media/${frame.media_id}/data/${kind}.png?size=1024`
      + `&source=prediction&p=${frame.frame_prediction_id}&${riskQuery()}`, ["classes", "confidence", "risk"]);
    if (current() === frame) state.grids = grids;
  }

  // ---- plot ---------------------------------------------------------------------------------------------------
  /** The frames with their raw shares under the table, rule and buffers shown: the server's (timeline.json?table=
   * &rule=&buffers=), the same maps as the frame's risk layer and readout. */
  function plotFrames() {
    return state.frames.map((f) => ({ ...f, raw_shares: f.level_shares }));
  }

  function drawPlot() {
    plot.setAttribute("viewBox", `0 0 ${PLOT_W} ${PLOT_H}`);
    const tspan = span(state.frames, duration);
    const areas = stackedAreas(plotFrames(), state.mode, levels.length, PLOT_W, PLOT_H, tspan);
    const nodes = areas.map((points, lv) => {
      const poly = svg("polygon", { points, fill: rgb(levels[lv].color), class: `level level-${lv}` });
      poly.append(Object.assign(svg("title"), { textContent: `${lv} ${levels[lv].name}` }));
      return poly;
    });
    const ticks = state.frames.map((f) => svg("line", { x1: timeToX(f.t_s, tspan, PLOT_W), x2: timeToX(f.t_s, tspan, PLOT_W),
      y1: PLOT_H - 4, y2: PLOT_H, class: "tick" }));
    const cursor = svg("line", { id: "plot-cursor", y1: 0, y2: PLOT_H, class: "cursor" });
    plot.replaceChildren(...nodes, ...ticks, cursor);
    const shown = state.mode === "remembered" && hasMemory() ? "remembered" : "raw";
    const run = state.tl && state.tl.run;
    byId("plot-caption").textContent = state.frames.length
      ? `${shown} risk level shares of ${state.frames.length} sampled frame(s), 0–${tspan[1].toFixed(1)} s`
        + (shown === "raw" ? ` · ${tableLabel(state.table)} · ${rulesOf(state.frames)}` : ` · memory ${run.window} frames, decay ${run.decay}`
          + " (computed with the run's table)") + " · click to jump"
      : "no analysed frames yet";
    drawCursor();
  }

  function drawCursor() {
    const cursor = byId("plot-cursor");
    if (!cursor || !current()) return;
    const x = timeToX(current().t_s, span(state.frames, duration), PLOT_W);
    cursor.setAttribute("x1", x);
    cursor.setAttribute("x2", x);
  }

  plot.addEventListener("click", (e) => {
    if (!state.frames.length) return;
    const r = plot.getBoundingClientRect();
    const t = xToTime(((e.clientX - r.left) / r.width) * PLOT_W, span(state.frames, duration), PLOT_W);
    stop();
    showFrame(nearestFrame(state.frames, t));
  });

  // ---- side panels --------------------------------------------------------------------------------------------
  function renderShares() {
    const f = current();
    const box = byId("shares");
    if (!f) return box.replaceChildren(el("p", { class: "meta" }, "no frame yet"));
    const rows = (shares, label) => [el("p", { class: "meta" }, label), ...shareRows(shares)];
    box.replaceChildren(...rows(f.level_shares, `raw under ${f.shares_rule} (run: max level ${f.raw_max})`),
      ...(f.remembered_shares ? rows(f.remembered_shares, `remembered (max level ${f.remembered_max}`
        + `${f.aligned === false ? ", alignment lost: memory cleared" : ""})`) : []));
  }

  function renderRun() {
    const run = state.tl.run;
    const box = byId("run");
    const badge = byId("status");
    if (!run) {
      badge.textContent = "not analysed";
      return box.replaceChildren(el("p", {}, "no analysis yet"));
    }
    const job = run.job;
    badge.textContent = run.status === "running" && job ? `running ${Math.round(100 * job.progress)}%` : run.status;
    badge.className = `badge ${run.status}`;
    const rate = run.rate_fps === null ? "every frame" : `${run.rate_fps} frames/s`;
    const range = run.start_s !== null || run.end_s !== null ? ` · ${run.start_s ?? 0}–${run.end_s ?? "end"} s` : "";
    const rows = [el("p", {}, `${run.status}${job && job.stage ? ` (${job.stage})` : ""}`),
      el("p", { class: "meta" }, `${rate}${range} · memory ${run.window} frames, decay ${run.decay} · `
        + `${state.frames.length}/${run.total_frames ?? "?"} frames`)];
    if (job && active()) {
      rows.push(el("progress", { max: 1, value: job.progress }));
      if (run.status !== "cancelling") {
        rows.push(el("button", { type: "button", id: "cancel", onclick: () => cancel(job.id) }, "Cancel"));
      }
    }
    if (run.error) rows.push(el("p", { class: "error" }, run.error));
    if (run.model_name) rows.push(el("p", { class: "meta" }, `model ${run.model_name} ${run.model_version}`));
    const proc = state.tl.summary && state.tl.summary.processing;
    if (proc && proc.frames_per_s) rows.push(el("p", { class: "meta" }, `${proc.frames_per_s} frames/s`));
    box.replaceChildren(...rows);
    byId("mode-remembered").disabled = !hasMemory();
  }

  // every labelled frame, sampled in this run or an earlier one: attached ones jump to their frame,
  // detached ones (frames this run does not sample) open in the editor, so no correction is out of reach
  function renderCorrections() {
    const items = (state.tl && state.tl.corrections) || [];
    byId("corrections-card").hidden = !items.length && byId("propagate-result").hidden;
    byId("corrections").replaceChildren(...items.map((c) => {
      const what = (c.t_s === null ? c.filename : `t = ${c.t_s.toFixed(2)} s (video frame ${c.index})`)
        + (c.label_version ? ` · v${c.label_version} ${c.label_status}` : " · no label yet") + carriedNote(c);
      const link = c.detached
        ? el("a", { href: `/media/${c.media_id}`, class: "detached", title: "a frame of an earlier analysis that this run does not sample; its labels stay" }, `${what} · earlier run`)
        : el("a", { href: "#", onclick: (e) => { e.preventDefault(); showFrame(c.position); } }, what);
      return el("li", { "data-media-id": c.media_id, "data-detached": c.detached ? "true" : "false",
        "data-propagated": c.propagated_from ? "true" : "false", class: c.propagated_from ? "propagated" : null }, link);
    }));
  }

  function renderOutputs() {
    const files = state.tl.files;
    const video = byId("annotated");
    if (!files) {
      video.removeAttribute("src");
      byId("downloads").textContent = "Available when the analysis is done.";
      return;
    }
    const src = files["annotated.mp4"];
    if (video.getAttribute("src") !== src) video.src = src;
    byId("downloads").replaceChildren("Download: ",
      el("a", { href: src, download: "", id: "download-mp4" }, "annotated.mp4"), " · ",
      el("a", { href: files["shares.csv"], download: "", id: "download-csv" }, "shares.csv"), " · ",
      el("a", { href: files["shares.json"], download: "", id: "download-json" }, "shares.json"));
  }

  async function loadTimeline() {
    clearTimeout(state.pollTimer);
    const before = state.frames.length;
    state.tl = await api(`/api/media/${mediaId}/timeline.json?${riskQuery()}`);
    const samePrediction = state.frames.length && state.tl.frames.length
      && state.frames[0].prediction_id === state.tl.frames[0].prediction_id;
    state.frames = state.tl.frames;
    showDomainBanner(state.tl.media.prediction && state.tl.media.prediction.domain);
    renderRun();
    renderOutputs();
    renderCorrections();
    renderFix();
    drawPlot();
    if (state.frames.length && (state.pos < 0 || !samePrediction || state.pos >= state.frames.length)) {
      const start = state.startT === null ? 0 : nearestFrame(state.frames, Number(state.startT));
      state.startT = null;
      await showFrame(start);
    } else if (state.frames.length !== before) {
      renderShares();
    }
    app.dataset.ready = state.frames.length ? "true" : "false";
    app.dataset.status = state.tl.run ? state.tl.run.status : "none";
    if (active()) state.pollTimer = setTimeout(loadTimeline, 1000);
  }

  async function cancel(jobId) {
    try {
      await api(`/api/jobs/${jobId}/cancel`, { method: "POST" });
    } catch (err) {
      byId("process-error").textContent = err.message;
    }
    loadTimeline();
  }

  byId("opt-every")?.addEventListener("change", (e) => { byId("opt-rate").disabled = e.target.checked; });
  byId("process-form")?.addEventListener("submit", async (e) => { // the form is only there for analysts
    e.preventDefault();
    const corrected = ((state.tl && state.tl.corrections) || []).length;
    const frames = state.frames ? state.frames.length : 0;
    if (frames && !window.confirm(`Reprocess replaces this run's ${frames} analysed frames${corrected
      ? `. The ${corrected} frame correction(s) stay: on the timeline where the new run samples the same frames,`
        + " else listed under Frame corrections" : ""}. Go on?`)) return;
    const num = (id) => (byId(id).value === "" ? null : Number(byId(id).value));
    const body = { rate_fps: byId("opt-every").checked ? null : num("opt-rate"), start_s: num("opt-start"),
      end_s: num("opt-end"), window: num("opt-window") ?? 0, decay: num("opt-decay") ?? 0, table: state.table.id };
    byId("process-error").textContent = "";
    try {
      await api(`/api/media/${mediaId}/process`, { method: "POST", json: body });
      state.pos = -1;
      await loadTimeline();
    } catch (err) {
      byId("process-error").textContent = err.message;
    }
  });

  function fillForm(run) {
    if (!run || !byId("process-form")) return;
    byId("opt-every").checked = run.rate_fps === null;
    byId("opt-rate").disabled = run.rate_fps === null;
    if (run.rate_fps !== null) byId("opt-rate").value = run.rate_fps;
    byId("opt-start").value = run.start_s ?? "";
    byId("opt-end").value = run.end_s ?? "";
    byId("opt-window").value = run.window;
    byId("opt-decay").value = run.decay;
  }

  // ---- correction of the current frame (the viewer's mask editor on the frame as a media) ---------------------
  function correction(pos) {
    return ((state.tl && state.tl.corrections) || []).find((c) => c.position === pos);
  }

  function correctFrame() {
    const f = current();
    if (!f || !byId("correct-frame")) return; // no correcting for this role
    stop();
    location.assign(`/media/${f.media_id}#edit`);
  }

  // ---- carrying the current frame's correction to its neighbours (drafts where the frames align) ---------------
  function renderFix() {  // the frame label's correction state and the carry control (shown for a corrected frame)
    const f = current();
    if (!f) return;
    const fix = correction(state.pos);
    byId("frame-label").textContent = `frame ${state.pos + 1}/${state.frames.length} · video frame ${f.index}`
      + ` · t = ${f.t_s.toFixed(2)} s`
      + (fix && fix.label_version ? ` · correction v${fix.label_version} ${fix.label_status}${carriedNote(fix)}` : "");
    const controls = byId("propagate-controls");
    if (controls) controls.hidden = !(fix && fix.label_version) || active();
  }

  function renderPropagation(res) {
    const box = byId("propagate-result");
    const src = res.source;
    const rows = res.neighbours.map((n) => el("li", { class: n.status, "data-index": n.index, "data-status": n.status },
      `t = ${n.t_s.toFixed(2)} s (video frame ${n.index}): `
      + (n.status === "saved" ? `draft v${n.label_version} saved` : `skipped, ${n.reason}`)
      + (n.inliers !== null ? ` · ${n.inliers} inliers` : "")));
    const saved = res.neighbours.filter((n) => n.status === "saved").length;
    box.replaceChildren(el("p", { class: "meta" }, `v${src.version} of t = ${src.t_s.toFixed(2)} s carried to ${saved}`
      + ` of ${res.neighbours.length} neighbouring frame(s) (at least ${res.min_inliers} inliers):`),
    el("ul", { id: "propagate-list" }, rows),
    el("p", { class: "meta" }, "Open a carried draft from the list below to accept (submit) or edit it."));
    box.hidden = false;
    byId("corrections-card").hidden = false;
  }

  async function propagateFrame() {
    const fix = correction(state.pos);
    const button = byId("propagate-frame");
    if (!button || !fix || !fix.label_version) return;
    stop();
    byId("correct-error").textContent = "";
    button.disabled = true;
    try {
      const span = Math.max(1, Math.min(5, Number(byId("propagate-span").value) || 2));
      renderPropagation(await api(`/api/media/${fix.media_id}/propagate`, { method: "POST", json: { span } }));
      await loadTimeline();
    } catch (err) {
      byId("correct-error").textContent = err.message;
    } finally {
      button.disabled = false;
    }
  }

  // ---- play / step / mode -------------------------------------------------------------------------------------
  async function play() {
    if (!state.frames.length) return;
    state.playing = true;
    byId("play").textContent = "❚❚ pause";
    if (state.pos >= state.frames.length - 1) await showFrame(0, { grids: false });
    while (state.playing && state.pos < state.frames.length - 1) {
      const t0 = performance.now();
      const gap = 1000 * (state.frames[state.pos + 1].t_s - current().t_s);
      await showFrame(state.pos + 1, { grids: false });
      await new Promise((r) => setTimeout(r, Math.max(0, gap - (performance.now() - t0))));
    }
    stop();
  }

  function stop() {
    if (!state.playing) return;
    state.playing = false;
    byId("play").textContent = "▶ play";
    if (current()) loadGrids(current());
  }

  function step(d) {
    stop();
    showFrame(state.pos + d);
  }

  function setMode(mode) {
    state.mode = mode === "remembered" && hasMemory() ? "remembered" : "raw";
    byId(`mode-${state.mode}`).checked = true;
    app.dataset.mode = state.mode;
    drawPlot();
    if (current()) showFrame(state.pos, { grids: false });
  }

  function setShown(layer, on) {
    state.shown[layer] = on;
    byId(`toggle-${layer}`).checked = on;
    if (current()) showFrame(state.pos, { grids: false });
  }

  byId("play").addEventListener("click", () => (state.playing ? stop() : play()));
  byId("step-back").addEventListener("click", () => step(-1));
  byId("step-forward").addEventListener("click", () => step(1));
  byId("correct-frame")?.addEventListener("click", correctFrame);
  byId("propagate-frame")?.addEventListener("click", propagateFrame);
  for (const input of document.querySelectorAll("input[name=risk-mode]")) {
    input.addEventListener("change", () => setMode(input.value));
  }
  bindLayerRows(state.shown, setShown);
  bindKeys("input, select, textarea, video", state.shown, setShown, {
    arrowleft: () => step(-1),
    arrowright: () => step(1),
    " ": () => (state.playing ? stop() : play()),
    m: () => setMode(state.mode === "raw" ? "remembered" : "raw"),
    e: correctFrame,
    0: fit,
    home: fit,
  }, [["← →", "previous / next frame"], ["Space", "play / pause"], ["m", "raw or remembered risk"],
    ["e", "correct this frame in the mask editor"], ["0 · Home", "fit the frame"]]);

  // ---- tables and start ---------------------------------------------------------------------------------------
  function showTable() {
    byId("table-shown").textContent = `raw risk under ${tableLabel(state.table)}`;
  }

  async function loadTables() {
    Object.assign(state, await tablePicker(async (table) => {
      state.table = table;
      showTable();
      await loadTimeline(); // the frames' shares under this table
      if (current()) showFrame(state.pos); // its layer and readout too
    }));
    showTable();
  }

  /** The decision rule and buffers selects (the viewer's): a change redraws the frames' shares, the frame's risk
   * layer and its readout under the new setting. */
  const redraw = async () => {
    await loadTimeline();
    if (current()) await showFrame(state.pos);
  };
  bindQuerySelect(state, "rule-select", "rule", ["conservative", "argmax"], redraw);
  bindQuerySelect(state, "buffers-select", "buffers", ["default", "none"], redraw);
  await loadTables();
  fit();
  await loadTimeline();
  fillForm(state.tl.run);
}
