// Risk-table editor logic without the DOM: diffs, import parsing, request bodies (node --test covers it).
// diffLevels and parseEntries are the server's rules (app/services/risk_tables.py public's diff,
// app/risk/tables.py parse_entries), kept in step by tests/fixtures/parity (tests/web/js/parity.test.mjs).

/** [{class_id, name, old, new}] where `after` differs from `before` (both arrays of 24 levels), in class order. */
export function diffLevels(before, after, classes) {
  return classes
    .filter((c) => before[c.id] !== after[c.id])
    .map((c) => ({ class_id: c.id, name: c.name, old: before[c.id], new: after[c.id] }));
}

/**
 * Python's repr() of a decoded JSON value, as the server's messages quote one (3, 'x', None, True, [1], {'a': 1}).
 * JSON cannot tell 2 from 2.0 once parsed here; the server refuses 2.0 when the table is saved.
 */
export function pyRepr(v) {
  if (v === null || v === undefined) return "None";
  if (typeof v === "boolean") return v ? "True" : "False";
  if (typeof v === "string") {
    const q = v.includes("'") && !v.includes('"') ? '"' : "'";
    const body = v.replace(/\\/g, "\\\\").replace(/\n/g, "\\n").replace(/\r/g, "\\r").replace(/\t/g, "\\t");
    return q + (q === "'" ? body.replace(/'/g, "\\'") : body) + q;
  }
  if (Array.isArray(v)) return `[${v.map(pyRepr).join(", ")}]`;
  if (typeof v === "object") return `{${Object.entries(v).map(([k, x]) => `${pyRepr(k)}: ${pyRepr(x)}`).join(", ")}}`;
  return String(v);
}

const isInt = (v) => typeof v === "number" && Number.isInteger(v);

/**
 * The level per class id of a list of {class_id, level[, name]} entries, or an Error with the server's message:
 * the same checks, in the same order, as app/risk/tables.py parse_entries (kept in step by the parity fixture
 * tests/fixtures/parity/risk_table_entries.json).
 */
export function parseEntries(entries, classes, numLevels = 6) {
  if (!Array.isArray(entries)) throw new Error("'entries' must be a list of {class_id, level} objects");
  const levels = new Array(classes.length).fill(undefined);
  for (const [i, e] of entries.entries()) {
    if (!e || typeof e !== "object" || Array.isArray(e) || !Object.hasOwn(e, "class_id") || !Object.hasOwn(e, "level")) {
      throw new Error(`entry ${i} must be an object with 'class_id' and 'level'`);
    }
    const { class_id: cid, level: lv } = e;
    if (!isInt(cid) || cid < 0 || cid >= classes.length) {
      throw new Error(`entry ${i}: unknown class_id ${pyRepr(cid)} (expected 0..${classes.length - 1})`);
    }
    if (!isInt(lv) || lv < 0 || lv >= numLevels) {
      throw new Error(`entry ${i} (${classes[cid].name}): level ${pyRepr(lv)} is outside 0..${numLevels - 1}`);
    }
    if (Object.hasOwn(e, "name") && e.name !== classes[cid].name) {
      throw new Error(`entry ${i}: class_id ${cid} is ${pyRepr(classes[cid].name)}, not ${pyRepr(e.name)}`);
    }
    if (levels[cid] !== undefined) throw new Error(`class ${cid} (${classes[cid].name}) appears twice`);
    levels[cid] = lv;
  }
  const missing = classes.filter((c) => levels[c.id] === undefined).map((c) => c.name);
  if (missing.length) throw new Error(`table misses classes: ${missing.join(", ")}`);
  return levels;
}

/** Parse an exported/hand-written table JSON: {name, note, levels[24]}; throws Error with a message. */
export function parseImport(text, classes, numLevels = 6) {
  let data;
  try {
    data = JSON.parse(text);
  } catch (err) {
    throw new Error(`not valid JSON (${err.message})`);
  }
  if (!data || typeof data !== "object" || Array.isArray(data)) throw new Error("a risk table must be a JSON object");
  const levels = parseEntries(data.entries, classes, numLevels);
  return { name: typeof data.name === "string" ? data.name : "", note: typeof data.note === "string" ? data.note : "",
    levels };
}

/** Body of POST /api/risk-tables. */
export function tableBody(name, note, levels, classes) {
  return { name, note, entries: classes.map((c) => ({ class_id: c.id, name: c.name, level: levels[c.id] })) };
}
