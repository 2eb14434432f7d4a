// The browser's copies of server rules give what the server's Python gives: each fixture of
// tests/fixtures/parity holds inputs and the Python outputs (written by tests/parity.py; tests/ml/test_parity.py
// checks the files against Python). See docs/architecture.md, "Shared rules".
import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { test } from "node:test";

import { countChanged, diffAt } from "../../../static/js/compare.js";
import { maskIndices } from "../../../static/js/editor/assist.js";
import { redChannel, superpixelIds } from "../../../static/js/editor/tools.js";
import { sample } from "../../../static/js/readout.js";
import { diffLevels, parseEntries, parseImport } from "../../../static/js/table_logic.js";

const fixture = (name) => JSON.parse(readFileSync(new URL(`../../fixtures/parity/${name}.json`, import.meta.url), "utf8"));

test("risk-table entries: the same levels or the same refusal as app/risk/tables.py", () => {
  const { classes, num_levels: numLevels, cases } = fixture("risk_table_entries");
  assert.ok(cases.length > 20);
  for (const c of cases) {
    if (c.error === undefined) {
      assert.deepEqual(parseEntries(c.entries, classes, numLevels), c.levels, c.what);
      const imported = parseImport(JSON.stringify({ name: "t", entries: c.entries }), classes, numLevels);
      assert.deepEqual(imported.levels, c.levels, c.what);
    } else {
      assert.throws(() => parseEntries(c.entries, classes, numLevels), { message: c.error }, c.what);
      assert.throws(() => parseImport(JSON.stringify({ entries: c.entries }), classes, numLevels),
        { message: c.error }, c.what);
    }
  }
});

test("level changes between table versions: app/services/risk_tables.py public's diff", () => {
  const { classes, cases } = fixture("table_diff");
  for (const c of cases) assert.deepEqual(diffLevels(c.before, c.after, classes), c.diff, c.what);
});

test("data PNGs decode to the values the server encoded", () => {
  const { cases } = fixture("data_pngs");
  for (const c of cases) {
    const { width: w, height: h } = c;
    const rgba = Uint8ClampedArray.from(c.rgba);
    assert.equal(rgba.length, 4 * w * h, c.what);
    const grid = { data: rgba, width: w, height: h };
    const centres = Array.from({ length: w * h }, (_, i) => [(i % w) + 0.5, Math.floor(i / w) + 0.5]);
    if (c.kind === "grey") {
      assert.deepEqual([...redChannel(rgba)], c.values, c.what);
      assert.deepEqual(centres.map(([x, y]) => sample(grid, x, y, w, h)), c.values, c.what);
    } else if (c.kind === "superpixels") {
      assert.deepEqual([...superpixelIds(rgba, w, h, w, h)], c.ids, c.what);
    } else if (c.kind === "grabcut") {
      assert.deepEqual([...maskIndices(rgba)], c.indices, c.what);
    } else if (c.kind === "diff") {
      assert.equal(countChanged(rgba), c.changed, c.what);
      assert.deepEqual(centres.map(([x, y]) => diffAt(grid, x, y, w, h)), c.pixels, c.what);
    } else {
      assert.fail(`unknown fixture kind ${c.kind}`);
    }
  }
});
