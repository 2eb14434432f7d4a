// The account page: one's API tokens (create with an expiry, shown once; revoke) and, for admins, everyone's
// tokens and the users (create, disable, enable). Every action goes through the JSON API.

import { api } from "./api.js";
import { el } from "./dom.js";

/** The tokens (and, for admins, the users), loaded now; the forms bound. */
export function startAccountPage() {
  const app = document.getElementById("tokens-app");
  const isAdmin = app.dataset.admin === "true";
  const everyone = document.getElementById("token-everyone");

  function when(iso) {
    return iso ? iso.replace("T", " ").slice(0, 16) : "never";
  }

  const daysInput = document.getElementById("token-days");

  /** When a token made now would expire: after the days asked, but (made from this browser session) no later than
   * the session's end (app.services.accounts.create_token), so the form says what the token will get. */
  function expiryPreview() {
    const days = Number(daysInput.value) || 0;
    const byDays = new Date(Date.now() + days * 86400e3);
    const end = app.dataset.sessionEnds ? new Date(`${app.dataset.sessionEnds}Z`) : null;
    const capped = end !== null && end < byDays;
    const at = when((capped ? end : byDays).toISOString());
    return capped ? `It will expire ${at} UTC, when this browser session ends (or at logout), before ${days} days: `
      + "a token made here never outlives the session it was made in."
      : `It will expire ${at} UTC.`;
  }

  function showExpiry() {
    document.getElementById("token-expiry").textContent = expiryPreview();
  }
  daysInput.addEventListener("input", showExpiry);
  showExpiry();

  function show(id, text) {
    const node = document.getElementById(id);
    node.textContent = text || "";
    node.hidden = !text;
  }

  async function loadTokens() {
    const rows = await api(`/api/tokens${everyone?.checked ? "?everyone=true" : ""}`);
    const body = document.querySelector("#tokens tbody");
    body.replaceChildren(...rows.map((t) => {
      const state = t.active ? "active" : t.revoked_at ? `revoked ${when(t.revoked_at)}` : "expired";
      const revoke = t.active ? el("button", { type: "button", class: "revoke", "data-id": t.id,
        onclick: () => revokeToken(t) }, "Revoke") : "";
      return el("tr", { "data-token-id": t.id }, el("td", {}, t.id), el("td", {}, t.username),
        el("td", {}, t.name || "—", t.from_session ? el("span", { class: "meta" }, " (this browser session)") : ""),
        el("td", {}, when(t.created_at)), el("td", {}, when(t.expires_at)), el("td", { class: "state" }, state),
        el("td", {}, revoke));
    }));
    if (!rows.length) body.append(el("tr", {}, el("td", { colspan: 7 }, "No tokens yet.")));
  }

  async function revokeToken(t) {
    if (!window.confirm(`Revoke token ${t.id} (${t.name || "unnamed"}) of ${t.username}? Scripts using it stop at once.`)) return;
    try {
      await api(`/api/tokens/${t.id}`, { method: "DELETE" });
      show("token-error", "");
    } catch (err) {
      show("token-error", err.message);
    }
    await loadTokens();
  }

  document.getElementById("token-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    try {
      const made = await api("/api/tokens", { method: "POST", json: {
        name: document.getElementById("token-name").value,
        expires_days: Number(document.getElementById("token-days").value) } });
      show("token-secret", `New token (copy it now, it is not shown again): ${made.token}  ·  expires ${when(made.expires_at)} UTC`);
      show("token-error", "");
    } catch (err) {
      show("token-error", err.message);
    }
    await loadTokens();
  });
  everyone?.addEventListener("change", loadTokens);

  async function loadUsers() {
    const rows = await api("/api/users");
    document.querySelector("#users tbody").replaceChildren(...rows.map((u) => {
      const action = u.disabled ? "enable" : "disable";
      return el("tr", { "data-user": u.username }, el("td", {}, u.id), el("td", {}, u.username), el("td", {}, u.role),
        el("td", { class: "state" }, u.disabled ? "disabled" : "enabled"), el("td", {}, when(u.created_at)),
        el("td", {}, el("button", { type: "button", class: action, onclick: () => setDisabled(u, action) },
          action === "disable" ? "Disable" : "Enable")));
    }));
  }

  async function setDisabled(u, action) {
    if (action === "disable" && !window.confirm(`Disable ${u.username}? Its sessions end and its tokens are revoked.`)) return;
    try {
      await api(`/api/users/${u.id}/${action}`, { method: "POST" });
      show("user-error", "");
    } catch (err) {
      show("user-error", err.message);
    }
    await Promise.all([loadUsers(), loadTokens()]);
  }

  document.getElementById("user-form")?.addEventListener("submit", async (event) => {
    event.preventDefault();
    try {
      await api("/api/users", { method: "POST", json: { username: document.getElementById("user-name").value,
        role: document.getElementById("user-role").value, password: document.getElementById("user-password").value } });
      show("user-error", "");
      event.target.reset();
    } catch (err) {
      show("user-error", err.message);
    }
    await loadUsers();
  });

  loadTokens();
  if (isAdmin) loadUsers();
}
