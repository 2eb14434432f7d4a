// Pure helpers shared by the pages: taxonomy access, percentages, share-bar segments, polling state.

export function taxonomy(doc = globalThis.document) {
  return JSON.parse(doc.getElementById("taxonomy").textContent);
}

export const rgb = (color) => `rgb(${color.join(",")})`;

export function pct(x, digits = 1) {
  return `${(100 * x).toFixed(digits)}%`;
}

/** [{level, share, color, name}] for the non-empty levels of a share vector. */
export function shareSegments(levelShares, levels) {
  return levelShares
    .map((share, i) => ({ level: i, share, color: rgb(levels[i].color), name: levels[i].name }))
    .filter((s) => s.share > 0);
}

/** True while some media still waits for, or runs, its prediction. */
export function needsPolling(items) {
  return items.some((m) => m.prediction && ["queued", "running"].includes(m.prediction.status));
}

export function statusText(prediction) {
  if (!prediction) return "no prediction";
  const job = prediction.job;
  if (prediction.status === "running" && job) return `running ${Math.round(100 * job.progress)}% (${job.stage})`;
  if (prediction.status === "queued" && job && job.queue_position != null) {
    return job.queue_position ? `queued (${job.queue_position} ahead)` : "queued (next)";
  }
  return prediction.status;
}

export function tableLabel(table) {
  return `${table.name} v${table.version}${table.is_default ? " (default)" : ""}`;
}

/** "level shares under conservative v2: …" for a gallery: each rule the listed shares are under, with its count. */
export function rulesText(items) {
  const counts = new Map();
  for (const m of items) if (m.risk && m.risk.rule) counts.set(m.risk.rule, (counts.get(m.risk.rule) || 0) + 1);
  if (!counts.size) return "";
  const parts = [...counts].map(([rule, n]) => (counts.size > 1 ? `${rule} (${n})` : rule));
  return `level shares under ${parts.join("; ")}`;
}
