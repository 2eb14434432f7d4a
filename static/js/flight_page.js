// Flight page: drag-and-drop / picker upload, gallery with per-image progress, sort/filter, retry, bulk actions.
// `startFlightPage` is called by the page's entry (static/js/pages/flight.js).
import { api } from "./api.js";
import { el, shareBar } from "./dom.js";
import { bindFlightForm } from "./flight_details.js";
import { needsPolling, pct, rulesText, shareSegments, statusText, taxonomy } from "./format.js";

/** The review priority (how much the model's doubt sits on level 4-5 and on pixels the decision rule decides). */
function reviewLine(r) {
  if (!r) return null;
  const parts = r.high_share == null ? r.basis
    : `uncertainty ${pct(r.uncertainty, 1)}, level 4-5 ${pct(r.high_share, 1)}, decided by the rule ${pct(r.flip_share, 1)}`
      + (r.high_doubt == null ? "" : `, doubt about people/vehicles ${pct(r.high_doubt, 2)}`);
  return el("span", { class: "meta review-score", title: `review priority: ${parts}`, "data-score": r.score },
    `review ${r.score.toFixed(3)}`);
}

/** "outside validated domain" with the reasons on hover, for a prediction whose check failed. */
function domainBadge(p) {
  const check = p && p.domain;
  if (!check || check.in_domain !== false) return null;
  return el("span", { class: "badge domain-outside", title: check.summary }, "outside validated domain");
}

/** "3 images, 1 video" (what the gallery lists). */
function countText(items) {
  const videos = items.filter((m) => m.kind === "video").length;
  const images = items.length - videos;
  const part = (n, word) => `${n} ${word}${n === 1 ? "" : "s"}`;
  return videos ? `${part(images, "image")}, ${part(videos, "video")}` : part(images, "image");
}

/** A refused file's message; a duplicate links the media of this flight that already holds it. */
function refusal(r) {
  return el("li", { class: "error", "data-duplicate-of": r.media_id ?? null }, r.error,
    r.media_id ? el("a", { href: `/media/${r.media_id}`, class: "duplicate-link" }, " open it") : null);
}

/** The flight page (#flight): its details form, the gallery with its filters, polling, bulk actions and uploads. */
export function startFlightPage() {
  const root = document.getElementById("flight");
  const flightId = root.dataset.flightId;
  const canRetry = root.dataset.canRetry === "true";
  const canDelete = root.dataset.canDelete === "true";
  const { levels } = taxonomy();
  bindFlightForm(flightId);
  const gallery = document.getElementById("gallery");
  const messages = document.getElementById("upload-messages");
  const controls = ["sort", "desc", "status-filter", "level-filter", "label-filter", "domain-filter", "name-filter"]
    .map((id) => document.getElementById(id));
  let timer = null;
  const selected = new Set(); // media ids ticked in the gallery (kept across refreshes while listed)
  let listed = [];

  function query() {
    const [sort, desc, status, level, label, domain, name] = controls;
    const q = new URLSearchParams({ sort: sort.value, desc: desc.checked });
    if (status.value) q.set("status", status.value);
    if (level.value) q.set("min_level", level.value);
    if (label.value) q.set("label_status", label.value);
    if (domain.value) q.set("domain", domain.value);
    if (name.value.trim()) q.set("name", name.value.trim());
    return q;
  }

  function card(m) {
    const p = m.prediction;
    const status = p ? p.status : "none";
    const progress = p && p.job && status !== "done" ? el("progress", { max: 1, value: p.job.progress }) : null;
    const retry = p && status === "failed" && p.job && canRetry
      ? el("button", { type: "button", class: "retry", onclick: () => retryJob(p.job.id) }, "Retry") : null;
    const risk = m.risk // the map of record's shares, else under the decision rule, else argmax (risk.rule says)
      ? [shareBar(shareSegments(m.risk.level_shares, levels)),
        el("span", { class: "meta", title: "max level: uncertain pixels at the level they are treated as" },
          `max level ${m.risk.max_level ?? "–"} · level 5 ${pct(m.risk.level_shares[5], 2)}` +
          ` · uncertain ${pct(m.risk.uncertain_share ?? 0, 2)} · people class ${pct(m.risk.person_share, 2)}`),
        el("span", { class: "meta shares-rule", title: `level shares under ${m.risk.rule}`, "data-rule": m.risk.rule },
          m.risk.rule_name || m.risk.rule)]
      : [];
    const tick = el("input", { type: "checkbox", class: "select", title: "select for the bulk actions",
      "aria-label": `select ${m.filename}`, checked: selected.has(m.id),
      onchange: (e) => { if (e.target.checked) selected.add(m.id); else selected.delete(m.id); showBulk(); } });
    return el("figure", { class: `thumb ${status}`, "data-media-id": m.id }, tick,
      el("a", { href: `/media/${m.id}` }, el("img", { src: `/api/media/${m.id}/image?size=256`, alt: m.filename,
        loading: "lazy" })),
      el("figcaption", {}, el("a", { href: `/media/${m.id}`, class: "name" }, m.filename),
        el("span", { class: `badge ${status}` }, statusText(p)),
        m.label_status ? el("span", { class: `badge label ${m.label_status}` }, `label v${m.label_version} ${m.label_status}`) : null,
        m.assignee ? el("span", { class: "badge assignee", title: "assigned to label it (their inbox)" }, `→ ${m.assignee}`) : null,
        domainBadge(p), progress, ...risk, reviewLine(m.review),
        p && p.error ? el("span", { class: "error" }, p.error) : null, retry,
        canDelete ? el("button", { type: "button", class: "delete", title: "delete this file with its predictions "
          + "and corrections", onclick: () => deleteMedia(m) }, "Delete") : null));
  }

  async function refresh() {
    clearTimeout(timer);
    try {
      const items = await api(`/api/flights/${flightId}/media?${query()}`);
      listed = items;
      for (const id of [...selected]) if (!items.some((m) => m.id === id)) selected.delete(id);
      gallery.replaceChildren(...items.map(card));
      showBulk();
      if (!items.length) gallery.append(emptyState());
      showReviewWalk(items);
      document.getElementById("gallery-count").textContent = countText(items);
      document.getElementById("gallery-rule").textContent = rulesText(items);
      if (needsPolling(items)) timer = setTimeout(refresh, 1000);
    } catch (err) {
      gallery.replaceChildren(el("p", { class: "error" }, err.message));
    }
  }

  /** The review walks start at the listed media of the highest review priority (the server's `review.score`) or
   * doubt about people and vehicles (`review.high_doubt`: also where the walk for retraining, `balanced`, starts);
   * the first of equals in upload order, as the server's. */
  function showReviewWalk(items) {
    const walks = [["review-walk", "uncertainty", "score"], ["doubt-walk", "high_doubt", "high_doubt"],
      ["retrain-walk", "balanced", "high_doubt"]];
    for (const [id, order, key] of walks) {
      const scored = items.filter((m) => m.review && m.review[key] != null);
      const link = document.getElementById(id);
      link.hidden = !scored.length;
      if (!scored.length) continue;
      const higher = (b, a) => b.review[key] > a.review[key] || (b.review[key] === a.review[key] && b.id < a.id);
      const first = scored.reduce((a, b) => (higher(b, a) ? b : a));
      link.href = `/media/${first.id}?order=${order}`;
    }
  }

  /** Why the gallery is empty: no uploads yet, or nothing matching the filters (named). */
  function emptyState() {
    const active = controls.filter((c) => c.tagName === "SELECT" && c.id !== "sort" && c.value)
      .map((c) => `${c.closest("label").firstChild.textContent.trim()} ${c.selectedOptions[0].textContent}`);
    const name = controls.at(-1).value.trim();
    if (name) active.push(`name contains "${name}"`);
    return el("p", { class: "empty", id: "gallery-empty" }, active.length
      ? `Nothing matches these filters (${active.join(", ")}).`
      : "No images or videos in this flight yet.");
  }

  async function deleteMedia(m) {
    if (!window.confirm(`Delete ${m.filename} with its predictions and corrections? This cannot be undone.`)) return;
    try {
      await api(`/api/media/${m.id}`, { method: "DELETE" });
    } catch (err) {
      messages.append(el("li", { class: "error" }, err.message));
    }
    refresh();
  }

  document.getElementById("delete-flight")?.addEventListener("click", async () => {
    if (!window.confirm("Delete this flight with all its images, videos, predictions and corrections? "
      + "This cannot be undone.")) return;
    try {
      await api(`/api/flights/${flightId}`, { method: "DELETE" });
      location.href = "/";
    } catch (err) {
      messages.append(el("li", { class: "error" }, err.message));
    }
  });

  async function retryJob(jobId) {
    try {
      await api(`/api/jobs/${jobId}/retry`, { method: "POST" });
    } catch (err) {
      messages.append(el("li", { class: "error" }, err.message));
    }
    refresh();
  }

  // ---- bulk actions over the ticked media (one request per item; failures listed by name) ------------------
  function chosen() {
    return listed.filter((m) => selected.has(m.id));
  }

  function showBulk() {
    const items = chosen();
    const failed = items.filter((m) => m.prediction && m.prediction.status === "failed" && m.prediction.job);
    const bar = document.getElementById("bulk-actions");
    bar.hidden = !listed.length;
    document.getElementById("bulk-count").textContent = `${items.length} selected`;
    const retry = document.getElementById("bulk-retry");
    if (retry) { retry.disabled = !failed.length; retry.textContent = `Retry failed (${failed.length})`; }
    const del = document.getElementById("bulk-delete");
    if (del) { del.disabled = !items.length; del.textContent = `Delete (${items.length})`; }
    const report = document.getElementById("bulk-report");
    if (report) {
      report.toggleAttribute("aria-disabled", !items.length);
      report.href = items.length
        ? `/api/flights/${flightId}/report.html?${items.map((m) => `media=${m.id}`).join("&")}` : "#";
    }
  }

  async function each(items, what, fn) {
    const errors = [];
    for (const [i, m] of items.entries()) {
      messages.replaceChildren(el("li", {}, `${what} ${i + 1}/${items.length}: ${m.filename}…`));
      try {
        await fn(m);
      } catch (err) {
        errors.push(el("li", { class: "error" }, `${m.filename}: ${err.message}`));
      }
    }
    messages.replaceChildren(el("li", { class: errors.length ? "error" : "ok" },
      `${what}: ${items.length - errors.length} of ${items.length} done`), ...errors);
    refresh();
  }

  document.getElementById("bulk-all")?.addEventListener("click", () => {
    const all = listed.every((m) => selected.has(m.id));
    for (const m of listed) { if (all) selected.delete(m.id); else selected.add(m.id); }
    for (const box of gallery.querySelectorAll("input.select")) box.checked = !all;
    showBulk();
  });
  document.getElementById("bulk-retry")?.addEventListener("click", () => each(
    chosen().filter((m) => m.prediction && m.prediction.status === "failed" && m.prediction.job), "Retry",
    (m) => api(`/api/jobs/${m.prediction.job.id}/retry`, { method: "POST" })));
  document.getElementById("bulk-assign")?.addEventListener("click", () => {
    const username = document.getElementById("bulk-assignee").value.trim() || null; // empty: assigned to nobody
    each(chosen().filter((m) => m.kind !== "video"), username ? `Assign to ${username}` : "Unassign",
      (m) => api(`/api/media/${m.id}/assignee`, { method: "PUT", json: { username } }));
  });
  document.getElementById("bulk-delete")?.addEventListener("click", () => {
    const items = chosen();
    if (!items.length || !window.confirm(`Delete ${items.length} file(s) with their predictions and corrections? `
      + "This cannot be undone.")) return;
    each(items, "Delete", async (m) => {
      await api(`/api/media/${m.id}`, { method: "DELETE" });
      selected.delete(m.id);
    });
  });

  document.getElementById("reprocess-flight")?.addEventListener("click", async (e) => {
    const out = document.getElementById("reprocess-result");
    e.target.disabled = true;
    try {
      const r = await api(`/api/flights/${flightId}/process`, { method: "POST" });
      out.textContent = `${r.queued.length} queued for the active model · ${r.current.length} already by it`
        + (r.busy.length ? ` · ${r.busy.length} still running` : "");
    } catch (err) {
      out.textContent = err.message;
    } finally {
      e.target.disabled = false;
    }
    refresh();
  });

  async function upload(files) {
    if (!files.length) return;
    const body = new FormData();
    for (const f of files) body.append("files", f, f.name);
    messages.replaceChildren(el("li", {}, `Uploading ${files.length} file(s)…`));
    try {
      const items = await api(`/api/flights/${flightId}/media`, { method: "POST", body });
      const refused = items.filter((i) => i.id === undefined);
      messages.replaceChildren(el("li", { class: "ok" }, `${items.length - refused.length} stored`),
        ...refused.map(refusal));
    } catch (err) {
      const refused = (err.body && err.body.items) || [];
      messages.replaceChildren(...(refused.length ? refused.map(refusal)
        : [el("li", { class: "error" }, err.message)]));
    }
    refresh();
  }

  const input = document.getElementById("file-input");
  const zone = document.getElementById("dropzone");
  if (zone) { // only for roles that may upload (the page leaves it out for the others)
    input.addEventListener("change", () => { upload([...input.files]); input.value = ""; });
    zone.addEventListener("dragover", (e) => { e.preventDefault(); zone.classList.add("over"); });
    zone.addEventListener("dragleave", () => zone.classList.remove("over"));
    zone.addEventListener("drop", (e) => {
      e.preventDefault();
      zone.classList.remove("over");
      upload([...e.dataTransfer.files]);
    });
  }
  for (const c of controls) c.addEventListener("change", refresh);
  controls.at(-1).addEventListener("input", () => { clearTimeout(timer); timer = setTimeout(refresh, 250); });
  refresh();
}
