// Model versions card of the viewer: which model is active, before/after IoU of retrained versions,
// activate (admin), retrain from accepted labels as a background job (admin), polled with its progress.
import { api } from "../api.js";
import { el } from "../dom.js";
import { taxonomy } from "../format.js";

const box = document.getElementById("model-versions");
const isAdmin = document.getElementById("models-card").dataset.admin === "true";
const msg = document.getElementById("retrain-msg");
const { classes } = taxonomy();
const f = (x) => (x === null || x === undefined ? "–" : x.toFixed(3));

function comparison(metrics) {
  if (!metrics || !metrics.corrected) return null;
  const rows = [];
  for (const name of ["corrected", "validation"]) {
    const m = metrics[name];
    if (!m) continue;
    rows.push(el("tr", {}, el("th", {}, name), el("td", {}, `class mIoU ${f(m.before.class_miou)} → ${f(m.after.class_miou)}`),
      el("td", {}, `risk mIoU ${f(m.before.risk_miou)} → ${f(m.after.risk_miou)}`)));
    rows.push(el("tr", {}, el("td", { colspan: 3, class: "meta" }, m.before.level_iou
      .map((b, i) => `L${i} ${f(b)}→${f(m.after.level_iou[i])}`).join(" · "))));
    rows.push(el("tr", {}, el("td", { colspan: 3, class: "meta" }, m.before.class_iou
      .map((b, i) => [b, m.after.class_iou[i], classes[i].name])
      .filter(([b, a]) => b !== null || a !== null).map(([b, a, name]) => `${name} ${f(b)}→${f(a)}`).join(" · "))));
  }
  return el("details", {}, el("summary", {}, "before / after IoU"), el("table", { class: "iou" }, rows));
}

async function refresh() {
  try {
    const versions = await api("/api/models");
    box.replaceChildren(...versions.map((v) => el("div", { class: "model-version", "data-model-id": v.id },
      el("span", { class: `badge ${v.is_active ? "accepted" : ""}` }, v.is_active ? "active" : v.source),
      ` ${v.name} ${v.version} · ${v.sha256.slice(0, 10)}`,
      v.is_active || !isAdmin ? null
        : el("button", { type: "button", class: "activate", onclick: () => activate(v.id) }, "Activate"),
      comparison(v.metrics))));
  } catch (err) {
    box.replaceChildren(el("p", { class: "error" }, err.message));
  }
}

async function activate(id) {
  try {
    await api(`/api/models/${id}/activate`, { method: "POST" });
    msg.textContent = "activated: new predictions use it";
  } catch (err) {
    msg.textContent = err.message;
  }
  refresh();
}

const ACTIVE = ["queued", "running", "cancelling"];

// "retrain running 42% (training: epoch 1 iter 12/40 loss 0.532)"; the job's progress and stage while active
function retrainText(s) {
  if (s.state === "idle") return "";
  const job = s.job || {};
  const pct = ACTIVE.includes(s.state) && job.progress ? ` ${Math.round(job.progress * 100)}%` : "";
  const stage = ACTIVE.includes(s.state) && job.stage ? ` (${job.stage})` : "";
  const done = s.state === "done" && s.model_version ? `: model version ${s.model_version}` : "";
  return `retrain ${s.state}${pct}${stage}${done}${s.error ? `: ${s.error}` : ""}`;
}

async function poll() {
  const s = await api("/api/models/retrain");
  msg.textContent = retrainText(s);
  if (ACTIVE.includes(s.state)) setTimeout(poll, 2000);
  else refresh();
}

document.getElementById("retrain")?.addEventListener("click", async () => {
  try {
    await api("/api/models/retrain", { method: "POST", json: {} });
  } catch (err) {
    msg.textContent = err.message;
    return;
  }
  poll();
});
refresh();
poll().catch(() => {});
