// The Models page's retrain card (issue 38, admins): how many accepted labels a retrain would use and the
// fewest that give it a held-out check, a confirmation that names both and the time budget (a warning below
// the minimum), the running job's progress and stage, and Cancel (POST /api/jobs/{id}/cancel).
import { api } from "./api.js";

/** The retrain card: its state now, polled while a retrain runs; start and cancel. */
export function bindRetrainCard() {
  const byId = (id) => document.getElementById(id);
  const ACTIVE = ["queued", "running", "cancelling"];
  let timer = 0;

  function render(s) {
    byId("retrain-labels").textContent = `${s.accepted_labels} accepted label(s) to train on; at least `
      + `${s.min_labels} give the new version a held-out check (fewer: its verdict is "untested").`;
    const job = s.job;
    const active = ACTIVE.includes(s.state);
    byId("retrain-start").disabled = active;
    byId("retrain-cancel").hidden = !active || s.state === "cancelling";
    byId("retrain-progress").hidden = !active;
    if (job) byId("retrain-progress").value = job.progress;
    byId("retrain-state").textContent = s.state === "idle" ? "no retrain yet"
      : `retrain job ${job.id}: ${s.state}${job.stage && job.stage !== s.state ? ` (${job.stage})` : ""}`
        + (active ? ` · ${Math.round(100 * job.progress)} %` : "")
        + (s.model_version ? ` · registered model version ${s.model_version}` : "") + (s.error ? ` · ${s.error}` : "");
    byId("retrain-card").dataset.state = s.state;
    clearTimeout(timer);
    if (active) timer = setTimeout(refresh, 1000);
  }

  async function refresh() {
    render(await api("/api/models/retrain"));
  }

  byId("retrain-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    const s = await api("/api/models/retrain");
    const minutes = Number(byId("retrain-minutes").value);
    const few = s.accepted_labels < s.min_labels
      ? `\n\nOnly ${s.accepted_labels} accepted label(s): with fewer than ${s.min_labels} none is held out, so nothing `
        + "will say whether the new version is better on images it did not see." : "";
    if (!window.confirm(`Retrain on ${s.accepted_labels} accepted label(s) for up to ${minutes} min (the time budget; `
      + `${byId("retrain-epochs").value} epoch(s) if sooner)?${few}`)) {
      byId("retrain-state").textContent = "not started";
      return;
    }
    try {
      render(await api("/api/models/retrain", { method: "POST", json: {
        epochs: Number(byId("retrain-epochs").value), max_minutes: minutes } }));
    } catch (err) {
      byId("retrain-state").textContent = err.message;
    }
  });

  byId("retrain-cancel").addEventListener("click", async () => {
    const s = await api("/api/models/retrain");
    if (!s.job || !window.confirm(`Cancel retrain job ${s.job.id}? No model is registered.`)) return;
    try {
      await api(`/api/jobs/${s.job.id}/cancel`, { method: "POST" });
    } catch (err) {
      byId("retrain-state").textContent = err.message;
    }
    refresh();
  });

  refresh().catch((err) => { byId("retrain-state").textContent = err.message; });
}
