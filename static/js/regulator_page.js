// Regulator page: check a downloaded report.json (signature, then its sha256 values against the database).
import { api } from "./api.js";
import { el } from "./dom.js";

const result = document.getElementById("verify-result");

document.getElementById("verify-file").addEventListener("change", async (event) => {
  const file = event.target.files[0];
  event.target.value = "";
  if (!file) return;
  let report;
  try {
    report = JSON.parse(await file.text());
  } catch {
    result.replaceChildren(el("p", { class: "error", id: "verify-verdict" }, `${file.name} is not JSON.`));
    return;
  }
  try {
    const r = await api("/api/reports/verify", { method: "POST", json: report });
    const verdict = r.valid ? `${file.name}: valid. The signature holds and all ${r.hashes_checked} sha256 values match.`
      : `${file.name}: NOT valid.`;
    result.replaceChildren(el("p", { class: r.valid ? "ok" : "error", id: "verify-verdict" }, verdict),
      r.signature_problem ? el("p", { class: "error" }, `Signature: ${r.signature_problem}.`) : null,
      r.hash_mismatches.length ? el("ul", { class: "error" }, r.hash_mismatches.map((m) => el("li", {}, m))) : null);
  } catch (err) {
    result.replaceChildren(el("p", { class: "error", id: "verify-verdict" }, err.message));
  }
});
