// Risk-table editor logic without the DOM: diffs, import parsing, request bodies (node --test covers it).

/** [{class_id, name, old, new}] where `after` differs from `before` (both arrays of 24 levels). */
export function diffLevels(before, after, classes) {
  return classes
    .filter((c) => before[c.id] !== after[c.id])
    .map((c) => ({ class_id: c.id, name: c.name, old: before[c.id], new: after[c.id] }));
}

/** Parse an exported/hand-written table JSON: {name, note, levels[24]}; throws Error with a message. */
export function parseImport(text, classes, numLevels = 6) {
  let data;
  try {
    data = JSON.parse(text);
  } catch (err) {
    throw new Error(`not valid JSON (${err.message})`);
  }
  if (!data || typeof data !== "object" || !Array.isArray(data.entries)) {
    throw new Error("a risk table must be an object with an 'entries' list");
  }
  const levels = new Array(classes.length).fill(undefined);
  for (const [i, e] of data.entries.entries()) {
    if (!e || !Number.isInteger(e.class_id) || e.class_id < 0 || e.class_id >= classes.length) {
      throw new Error(`entry ${i}: unknown class_id ${JSON.stringify(e && e.class_id)}`);
    }
    if (!Number.isInteger(e.level) || e.level < 0 || e.level >= numLevels) {
      throw new Error(`entry ${i} (${classes[e.class_id].name}): level ${JSON.stringify(e.level)} is outside 0..${numLevels - 1}`);
    }
    levels[e.class_id] = e.level;
  }
  const missing = classes.filter((c) => levels[c.id] === undefined).map((c) => c.name);
  if (missing.length) throw new Error(`table misses classes: ${missing.join(", ")}`);
  return { name: typeof data.name === "string" ? data.name : "", note: typeof data.note === "string" ? data.note : "",
    levels };
}

/** Body of POST /api/risk-tables. */
export function tableBody(name, note, levels, classes) {
  return { name, note, entries: classes.map((c) => ({ class_id: c.id, name: c.name, level: levels[c.id] })) };
}
