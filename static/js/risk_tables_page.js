// Risk-table editor: 24 class -> level selects, save as a new version, versions with diffs, default,
// import/export JSON.
import { api } from "./api.js";
import { el } from "./dom.js";
import { tableLabel, taxonomy } from "./format.js";
import { diffLevels, parseImport, tableBody } from "./table_logic.js";

/** The editor and the versions list, loaded with the default table. */
export function startRiskTables() {
  const { classes, levels } = taxonomy();
  const byId = (id) => document.getElementById(id);
  const canSave = byId("risk-tables-app").dataset.canSave === "true";
  const selects = classes.map((c) => byId(`level-${c.id}`));
  let tables = [];
  let base = null; // the version being edited

  const currentLevels = () => selects.map((s) => Number(s.value));

  function markChanges() {
    const changed = new Set(diffLevels(base.entries.map((e) => e.level), currentLevels(), classes).map((d) => d.class_id));
    selects.forEach((s, i) => {
      s.title = levels[Number(s.value)].definition;
      s.closest("tr").classList.toggle("changed", changed.has(i));
    });
  }

  function load(table, { name, note, levelsOverride } = {}) {
    base = table;
    byId("table-name").value = name ?? table.name;
    byId("table-note").value = note ?? "";
    const lv = levelsOverride ?? table.entries.map((e) => e.level);
    selects.forEach((s, i) => { s.value = String(lv[i]); });
    byId("editing-from").textContent = `from ${tableLabel(table)}`;
    byId("export").href = `/api/risk-tables/${table.id}/export`;
    markChanges();
    renderVersions();
  }

  function versionItem(t) {
    const diff = t.diff.length
      ? el("ul", { class: "diff" }, t.diff.map((d) => el("li", {}, `${d.name}: ${d.old} → ${d.new}`)))
      : el("p", { class: "meta" }, t.previous_id ? "no level changes" : "first version");
    return el("li", { class: `version${base && base.id === t.id ? " selected" : ""}`, "data-table-id": t.id },
      el("strong", {}, tableLabel(t)), " ",
      el("span", { class: "meta" }, `${t.created_at.slice(0, 16).replace("T", " ")}${t.author ? ` · ${t.author}` : ""}`),
      t.note ? el("p", {}, t.note) : null, diff,
      el("button", { type: "button", onclick: () => load(t) }, "Edit from this"), " ",
      t.is_default || !canSave ? null : el("button", { type: "button", class: "make-default", onclick: () => makeDefault(t.id) },
        "Make default"));
  }

  function renderVersions() {
    byId("versions").replaceChildren(...[...tables].reverse().map(versionItem));
  }

  async function refresh(selectId) {
    tables = await api("/api/risk-tables");
    const chosen = tables.find((t) => t.id === selectId) || tables.find((t) => t.is_default) || tables[0];
    load(chosen);
  }

  async function makeDefault(id) {
    try {
      await api(`/api/risk-tables/${id}/default`, { method: "POST" });
      await refresh(base.id);
    } catch (err) { // e.g. a role that may not change the default: say so instead of failing silently
      message(false, err.message);
    }
  }

  function message(ok, text) {
    byId("editor-error").textContent = ok ? "" : text;
    byId("editor-ok").textContent = ok ? text : "";
  }

  byId("editor").addEventListener("submit", async (e) => {
    e.preventDefault();
    try {
      const body = tableBody(byId("table-name").value.trim(), byId("table-note").value, currentLevels(), classes);
      const saved = await api("/api/risk-tables", { method: "POST", json: body });
      await refresh(saved.id);
      message(true, `saved ${tableLabel(saved)}`);
    } catch (err) {
      message(false, err.message);
    }
  });

  byId("import").addEventListener("change", async (e) => {
    const file = e.target.files[0];
    e.target.value = "";
    if (!file) return;
    try {
      const parsed = parseImport(await file.text(), classes, levels.length);
      load(base, { name: parsed.name || base.name, note: parsed.note, levelsOverride: parsed.levels });
      message(true, `imported ${file.name}: review and save to create a version`);
    } catch (err) {
      message(false, `${file.name}: ${err.message}`);
    }
  });

  for (const s of selects) s.addEventListener("change", markChanges);
  refresh(Number(byId("risk-tables-app").dataset.defaultId));
}
