import assert from "node:assert/strict";
import { test } from "node:test";

import { formatReadout, readout, sample } from "../../../static/js/readout.js";

const grid = (w, h, values) => ({ width: w, height: h, data: Uint8ClampedArray.from(values.flatMap((v) => [v, v, v, 255])) });

test("sample maps image coordinates onto a downscaled grid", () => {
  const g = grid(2, 1, [3, 15]);
  assert.equal(sample(g, 0, 0, 100, 50), 3);
  assert.equal(sample(g, 99, 49, 100, 50), 15);
});

test("readout names class, level and confidence; null outside", () => {
  const classes = Array.from({ length: 24 }, (_, i) => ({ name: `c${i}` }));
  const levels = Array.from({ length: 6 }, (_, i) => ({ name: `l${i}` }));
  const tableLevels = Array.from({ length: 24 }, (_, i) => i % 6);
  const ctx = { classGrid: grid(1, 1, [15]), confGrid: grid(1, 1, [255]), tableLevels, classes, levels };
  const r = readout(ctx, 5, 5, 10, 10);
  assert.deepEqual([r.className, r.level, r.levelName, r.confidence], ["c15", 3, "l3", 1]);
  assert.match(formatReadout(r), /c15 · risk 3 l3 · confidence 100%/);
  assert.equal(readout(ctx, -1, 5, 10, 10), null);
});

test("a risk grid (the server's map under its decision rule) gives the level instead of the table", () => {
  const classes = Array.from({ length: 24 }, (_, i) => ({ name: `c${i}` }));
  const levels = Array.from({ length: 6 }, (_, i) => ({ name: `l${i}` }));
  const tableLevels = Array.from({ length: 24 }, () => 0);
  const ctx = { classGrid: grid(1, 1, [3]), confGrid: null, riskGrid: grid(1, 1, [5]), tableLevels, classes, levels };
  assert.deepEqual([readout(ctx, 0, 0, 1, 1).level, readout(ctx, 0, 0, 1, 1).levelName], [5, "l5"]);
  const ignored = { ...ctx, riskGrid: grid(1, 1, [255]) };
  assert.equal(readout(ignored, 0, 0, 1, 1).level, undefined);
});

test("an uncertain risk value (10 + L) reads as 'uncertain, treat as level L'", () => {
  const classes = Array.from({ length: 24 }, (_, i) => ({ name: `c${i}` }));
  const levels = Array.from({ length: 6 }, (_, i) => ({ name: `l${i}` }));
  const tableLevels = Array.from({ length: 24 }, () => 0);
  const ctx = { classGrid: grid(1, 1, [3]), confGrid: null, riskGrid: grid(1, 1, [15]), tableLevels, classes, levels };
  const r = readout(ctx, 0, 0, 1, 1);
  assert.deepEqual([r.level, r.uncertain], [5, true]);
  assert.match(formatReadout(r), /uncertain, treat as risk 5 l5/);
  const probable = readout({ ...ctx, riskGrid: grid(1, 1, [5]) }, 0, 0, 1, 1);
  assert.deepEqual([probable.level, probable.uncertain], [5, false]);
});
