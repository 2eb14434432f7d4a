// Models page (issue 38): every model version in a column, its card's validation figures in rows side by side
// with the held-out verdict of a retrained one; an admin activates a version after a confirmation that lists what
// changes from the active one, and the header's model badge follows.
import { api } from "./api.js";
import { el } from "./dom.js";
import { showActiveModel } from "./model_badge.js";

/** The versions table and the activate buttons, loaded now. */
export function startModelsPage() {
  const app = document.getElementById("models-app");
  const isAdmin = app.dataset.admin === "true";
  const msg = document.getElementById("models-msg");
  const num = (x) => (x === null || x === undefined ? "–" : x.toFixed(3));
  const pct = (x) => (x === null || x === undefined ? "–" : `${(100 * x).toFixed(2)} %`);

  /** [label, key, format, higher is better] of the card figures (app.services.model_versions.CARD_FIGURES). */
  const ROWS = [["class mIoU", "class_miou", num, true], ["risk mIoU", "risk_miou", num, true],
    ["person IoU", "person_iou", num, true], ["level 4/5 called ≤ 1", "high_risk_called_safe", pct, false],
    ["people called safe", "people_called_safe", pct, false], ["validation images", "images", (x) => x ?? "–", null],
    ["images/s", "images_per_s", (x) => (x == null ? "–" : x.toFixed(1)), null], ["measured on", "cpu", (x) => x || "–", null]];

  const label = (v) => `${v.name} ${v.version}`;

  function verdict(v) {
    const m = v.metrics;
    if (!m || !m.corrected) return "–";
    const got = m.verdict || { status: "unmeasured", reason: "no held-out corrections" };
    return el("span", { class: "verdict", title: got.reason, "data-verdict": got.status },
      { better: "not worse", worse: "worse", unmeasured: "untested" }[got.status] || got.status);
  }

  /** What activating ``v`` changes from ``active``: one line per figure both cards have, and a warning per worse one. */
  function changes(v, active) {
    if (!active) return [];
    return ROWS.filter(([, key, , up]) => up !== null && v.card[key] != null && active.card[key] != null)
      .map(([name, key, fmt, up]) => {
        const worse = up ? v.card[key] < active.card[key] : v.card[key] > active.card[key];
        return `${name} ${fmt(active.card[key])} → ${fmt(v.card[key])}${worse ? " (worse)" : ""}`;
      });
  }

  async function activate(v, active) {
    const lines = changes(v, active);
    const held = v.metrics && v.metrics.verdict && v.metrics.verdict.status !== "better"
      ? [`held-out verdict: ${v.metrics.verdict.reason}`] : [];
    const text = `Activate ${label(v)} (version ${v.id})${active ? ` instead of ${label(active)}` : ""}?\n\n`
      + `${[...lines, ...held].join("\n") || "No figures to compare."}\n\nNew predictions will use it; earlier ones `
      + "stay until re-processed.";
    if (!window.confirm(text)) {
      msg.textContent = `${label(v)} not activated`;
      return;
    }
    try {
      await api(`/api/models/${v.id}/activate`, { method: "POST" });
      msg.textContent = `${label(v)} is active: new predictions use it`;
      showActiveModel(v);
    } catch (err) {
      msg.textContent = err.message;
    }
    await refresh();
  }

  async function refresh() {
    const versions = await api("/api/models");
    const active = versions.find((v) => v.is_active);
    const head = el("tr", {}, el("th", {}, "Version"), ...versions.map((v) => el("th", {
      "data-model-id": v.id, class: v.is_active ? "active-model" : null },
    `${label(v)}`, el("br"), el("span", { class: "meta" }, `#${v.id} · ${v.source} · ${v.sha256.slice(0, 10)}`), el("br"),
    v.is_active ? el("span", { class: "badge accepted" }, "active")
      : isAdmin ? el("button", { type: "button", class: "activate", onclick: () => activate(v, active) }, "Activate") : null)));
    const body = ROWS.map(([name, key, fmt]) => el("tr", { "data-figure": key }, el("th", {}, name),
      ...versions.map((v) => el("td", { class: "n", title: v.card.error || "" }, v.card.error ? "no card" : fmt(v.card[key])))));
    body.push(el("tr", { "data-figure": "verdict" }, el("th", {}, "held-out verdict (retrained)"),
      ...versions.map((v) => el("td", {}, verdict(v)))));
    document.querySelector("#models-table thead").replaceChildren(head);
    document.querySelector("#models-table tbody").replaceChildren(...body);
    app.dataset.ready = "true";
  }

  refresh().catch((err) => { msg.textContent = err.message; });
}
