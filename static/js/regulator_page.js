// Regulator page: check a downloaded report.json (signature, then its sha256 values against the database) or
// report PDF (the signed JSON it embeds, checked the same way, and whether this exact file was issued here).
import { api, csrfToken } from "./api.js";
import { el } from "./dom.js";

/** The report check and the chain re-check; marks #verify-app ready once bound. */
export function bindVerifier() {
  const result = document.getElementById("verify-result");

  function show(ok, ...lines) { // lines left out (null) print nothing
    result.replaceChildren(el("p", { class: ok ? "ok" : "error", id: "verify-verdict" }, lines[0]),
      ...lines.slice(1).filter((line) => line !== null && line !== undefined));
  }

  /** A later report of the same flight: the checked PDF is genuine but no longer the newest evidence. */
  function supersededLine(r) {
    const later = r.issued && r.issued.superseded_by;
    return later ? el("p", { class: "warn", id: "verify-superseded" }, `Superseded by report ${later.report}, issued `
      + `${later.at.replace("T", " ")} to ${later.actor}: this one is not the newest evidence for flight ${r.flight}.`) : null;
  }

  document.getElementById("audit-recheck").addEventListener("click", async (event) => {
    event.preventDefault();
    const line = document.getElementById("audit-chain");
    event.target.setAttribute("aria-disabled", "true");
    try {
      const c = await api("/api/audit/chain");
      line.className = c.ok ? "ok" : "error";
      line.textContent = c.ok
        ? `Audit trail: the hash chain of all ${c.chained} events (of ${c.events}) checked ${c.checked_at.replace("T", " ")} UTC is intact.`
        : `Audit trail BROKEN at event ${c.broken_at}: ${c.reason} (checked ${c.checked_at.replace("T", " ")} UTC).`;
    } catch (err) {
      line.className = "error";
      line.textContent = err.message;
    } finally {
      event.target.removeAttribute("aria-disabled");
    }
  });

  async function checkPdf(file) {
    const res = await fetch("/api/reports/verify-pdf", {
      method: "POST", body: file,
      headers: { "Content-Type": "application/pdf", Accept: "application/json", "X-CSRF-Token": csrfToken() },
    });
    const r = await res.json();
    if (!res.ok) throw new Error(typeof r.detail === "string" ? r.detail : `${res.status} ${res.statusText}`);
    return r;
  }

  document.getElementById("verify-file").addEventListener("change", async (event) => {
    const file = event.target.files[0];
    event.target.value = "";
    if (!file) return;
    const isPdf = file.type === "application/pdf" || file.name.toLowerCase().endsWith(".pdf");
    try {
      let r;
      if (isPdf) {
        r = await checkPdf(file);
      } else {
        let report;
        try {
          report = JSON.parse(await file.text());
        } catch {
          show(false, `${file.name} is neither JSON nor a PDF.`);
          return;
        }
        r = await api("/api/reports/verify", { method: "POST", json: report });
      }
      const issued = isPdf ? (r.issued
        ? ` This exact PDF was issued here on ${r.issued.at.replace("T", " ")} to ${r.issued.actor}.`
        : " This exact PDF was NOT issued by this installation (changed, or made elsewhere).") : "";
      const verdict = r.valid
        ? `${file.name}: valid. The signature holds and all ${r.hashes_checked} sha256 values match.${issued}`
        : `${file.name}: NOT valid.${issued}`;
      show(r.valid, verdict, supersededLine(r),
        r.signature_problem ? el("p", { class: "error" }, `Signature: ${r.signature_problem}.`) : null,
        r.hash_mismatches.length ? el("ul", { class: "error" }, r.hash_mismatches.map((m) => el("li", {}, m))) : null);
    } catch (err) {
      show(false, err.message);
    }
  });
  document.getElementById("verify-app").dataset.ready = "true"; // the file input is bound
}
