// The annotator's inbox page (inbox.html, issue 38): the checked drafts are submitted in one batch
// (POST /api/labels/submit: all or none), then the page is read again. `bindDraftSubmit` is called by the
// page's entry (static/js/pages/inbox.js).
import { api } from "./api.js";

/** Wire the #submit-drafts form (absent while the annotator has no drafts). */
export function bindDraftSubmit() {
  const form = document.getElementById("submit-drafts");
  const msg = document.getElementById("submit-drafts-msg");
  form?.addEventListener("submit", async (e) => {
    e.preventDefault();
    const ids = [...form.querySelectorAll(".draft-pick:checked")].map((box) => Number(box.value));
    if (!ids.length) {
      msg.textContent = "check the drafts to submit";
      return;
    }
    const button = document.getElementById("submit-drafts-button");
    button.disabled = true;
    try {
      await api("/api/labels/submit", { method: "POST", json: { label_ids: ids } });
      location.reload();
    } catch (err) {
      msg.textContent = err.message;
      msg.className = "error";
      button.disabled = false;
    }
  });
}
