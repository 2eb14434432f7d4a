// Model versions card of the viewer: which model is active, before/after IoU of retrained versions,
// activate (admin), retrain from accepted labels as a background job (admin), polled with its progress.
import { api } from "../api.js";
import { el } from "../dom.js";
import { showActiveModel } from "../model_badge.js";
import { taxonomy } from "../format.js";

const f = (x) => (x === null || x === undefined ? "–" : x.toFixed(3));

// the before/after comparisons of a retrained version, in reading order (app/services/retraining.py COMPARISONS)
const COMPARISONS = [["held_out", "held-out corrections (not trained on)"],
  ["corrected", "trained-on corrections (optimistic)"], ["validation", "base validation set"]];
const pct = (x) => (x === null || x === undefined ? "–" : `${(100 * x).toFixed(2)} %`);

function comparison(metrics) {
  if (!metrics || !metrics.corrected) return null;
  const { classes } = taxonomy();
  const rows = [];
  for (const [name, title] of COMPARISONS) {
    const m = metrics[name];
    if (!m) continue;
    rows.push(el("tr", {}, el("th", {}, title), el("td", {}, `class mIoU ${f(m.before.class_miou)} → ${f(m.after.class_miou)}`),
      el("td", {}, `risk mIoU ${f(m.before.risk_miou)} → ${f(m.after.risk_miou)}`),
      el("td", {}, `level 4/5 called safe ${pct(m.before.high_risk_called_safe)} → ${pct(m.after.high_risk_called_safe)}`)));
    rows.push(el("tr", {}, el("td", { colspan: 4, class: "meta" }, m.before.level_iou
      .map((b, i) => `L${i} ${f(b)}→${f(m.after.level_iou[i])}`).join(" · "))));
    rows.push(el("tr", {}, el("td", { colspan: 4, class: "meta" }, m.before.class_iou
      .map((b, i) => [b, m.after.class_iou[i], classes[i].name])
      .filter(([b, a]) => b !== null || a !== null).map(([b, a, name]) => `${name} ${f(b)}→${f(a)}`).join(" · "))));
  }
  return el("details", {}, el("summary", {}, "before / after IoU"), el("table", { class: "iou" }, rows));
}

// what the held-out comparison says (older versions have no verdict: they were never tested on unseen images)
function verdictOf(metrics) {
  if (!metrics || !metrics.corrected) return null;
  return metrics.verdict || { status: "unmeasured", reason: "no held-out corrections: untested on unseen images" };
}

function verdictBadge(v) {
  if (!v) return null;
  const cls = { better: "done", worse: "failed", unmeasured: "queued" }[v.status];
  return el("span", { class: `badge verdict ${cls}`, title: v.reason, "data-verdict": v.status },
    v.status === "better" ? "held-out: not worse" : v.status === "worse" ? "held-out: worse" : "held-out: untested");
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

/** The card's versions and the retrain button (admins), loaded now and polled while a retrain runs. */
export function bindModelsPanel() {
  const box = document.getElementById("model-versions");
  const isAdmin = document.getElementById("models-card").dataset.admin === "true";
  const msg = document.getElementById("retrain-msg");

  async function refresh() {
    try {
      const versions = await api("/api/models");
      box.replaceChildren(...versions.map((v) => el("div", { class: "model-version", "data-model-id": v.id },
        el("span", { class: `badge ${v.is_active ? "accepted" : ""}` }, v.is_active ? "active" : v.source),
        ` ${v.name} ${v.version} · ${v.sha256.slice(0, 10)}`,
        " ", verdictBadge(verdictOf(v.metrics)),
        v.is_active || !isAdmin ? null
          : el("button", { type: "button", class: "activate", onclick: () => activate(v) }, "Activate"),
        verdictOf(v.metrics) ? el("p", { class: "meta verdict-reason" }, verdictOf(v.metrics).reason) : null,
        comparison(v.metrics))));
    } catch (err) {
      box.replaceChildren(el("p", { class: "error" }, err.message));
    }
  }

  async function activate(v) {
    const verdict = verdictOf(v.metrics);  // a retrained version not shown better on unseen images: ask first
    if (verdict && verdict.status !== "better"
        && !window.confirm(`Activate ${v.name} ${v.version}? ${verdict.reason}. New predictions would use it.`)) {
      msg.textContent = "not activated";
      return;
    }
    try {
      await api(`/api/models/${v.id}/activate`, { method: "POST" });
      showActiveModel(v);
      msg.textContent = "activated: new predictions use it";
    } catch (err) {
      msg.textContent = err.message;
    }
    refresh();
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
}
