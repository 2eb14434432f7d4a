import assert from "node:assert/strict";
import { test } from "node:test";

import { clampPosition, nearestFrame, sharesOf, span, stackedAreas, timeToX, xToTime }
  from "../../../static/js/timeline_logic.js";

const frames = [0, 0.5, 1, 1.5].map((t, i) => ({ t_s: t, position: i, raw_shares: [0.5, 0.5, 0], remembered_shares: i ? [0.25, 0.25, 0.5] : null }));

test("x <-> time and the nearest frame", () => {
  const s = span(frames, 2);
  assert.deepEqual(s, [0, 2]);
  assert.equal(timeToX(1, s, 200), 100);
  assert.equal(xToTime(50, s, 200), 0.5);
  assert.equal(xToTime(-5, s, 200), 0);
  assert.equal(nearestFrame(frames, 0.7), 1);
  assert.equal(nearestFrame(frames, 0.8), 2);
  assert.equal(nearestFrame(frames, 99), 3);
  assert.equal(nearestFrame([], 1), -1);
  assert.equal(clampPosition(-1, 4), 0);
  assert.equal(clampPosition(9, 4), 3);
});

test("stacked areas: one polygon per level, stacked to the top, remembered falls back to raw", () => {
  assert.deepEqual(sharesOf(frames[0], "remembered"), [0.5, 0.5, 0]);
  const raw = stackedAreas(frames, "raw", 3, 200, 100, [0, 2]);
  assert.equal(raw.length, 3);
  // level 0 spans y 100..50, level 1 50..0, level 2 is flat at the top
  assert.ok(raw[0].startsWith("0,50 50,50"));
  assert.ok(raw[1].startsWith("0,0 50,0"));
  assert.ok(raw[2].split(" ").every((p) => p.endsWith(",0")));
  const mem = stackedAreas(frames, "remembered", 3, 200, 100, [0, 2]);
  assert.ok(mem[2].includes("50,0") && mem[2].includes("50,50"));
  assert.deepEqual(stackedAreas([], "raw", 2, 10, 10, [0, 1]), ["", ""]);
});
