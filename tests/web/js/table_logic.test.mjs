import assert from "node:assert/strict";
import { test } from "node:test";

import { needsPolling, shareSegments } from "../../../static/js/format.js";
import { diffLevels, parseImport, tableBody } from "../../../static/js/table_logic.js";

const classes = Array.from({ length: 24 }, (_, i) => ({ id: i, name: `c${i}` }));
const entries = classes.map((c) => ({ class_id: c.id, level: 1 }));

test("diffLevels lists changed classes only", () => {
  const after = Array(24).fill(1);
  after[3] = 5;
  assert.deepEqual(diffLevels(Array(24).fill(1), after, classes), [{ class_id: 3, name: "c3", old: 1, new: 5 }]);
});

test("parseImport accepts an export and refuses bad tables with a message", () => {
  const parsed = parseImport(JSON.stringify({ id: 1, name: "t", version: 2, note: "n", entries }), classes);
  assert.equal(parsed.name, "t");
  assert.equal(parsed.levels.length, 24);
  assert.throws(() => parseImport("{", classes), /not valid JSON/);
  assert.throws(() => parseImport(JSON.stringify({ entries: entries.slice(1) }), classes), /misses classes: c0/);
  const bad = entries.map((e) => (e.class_id === 2 ? { ...e, level: 7 } : e));
  assert.throws(() => parseImport(JSON.stringify({ entries: bad }), classes), /c2\): level 7 is outside 0..5/);
});

test("tableBody and share helpers", () => {
  assert.equal(tableBody("t", "", Array(24).fill(0), classes).entries[23].class_id, 23);
  const levels = Array.from({ length: 6 }, (_, i) => ({ name: `l${i}`, color: [i, 0, 0] }));
  assert.deepEqual(shareSegments([0.5, 0, 0.5, 0, 0, 0], levels).map((s) => s.level), [0, 2]);
  assert.equal(needsPolling([{ prediction: { status: "done" } }, { prediction: { status: "queued" } }]), true);
  assert.equal(needsPolling([{ prediction: { status: "failed" } }]), false);
});
