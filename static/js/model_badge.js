// The header's model badge (base.html #model-status), brought up to date when a page activates a model version,
// so it never names the model that was active when the page loaded (issue 38).

/** Show model version ``v`` ({name, version, sha256}) as the active model in the header. */
export function showActiveModel(v) {
  const badge = document.getElementById("model-status");
  if (!badge) return;
  badge.textContent = `Model: ${v.name} ${v.version} (${v.sha256.slice(0, 12)})`;
  badge.title = badge.textContent;
  badge.className = "model-status model-ok";
}
