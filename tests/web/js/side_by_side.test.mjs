// The side-by-side pane's colouring of a label's id grid (static/js/side_by_side.js): class colours where the
// id is a class, clear where it is unlabelled (255) or unknown.
import assert from "node:assert/strict";
import { test } from "node:test";

import { colourIds, formatSide } from "../../../static/js/side_by_side.js";

const classes = [{ name: "unlabeled", color: [0, 0, 0] }, { name: "paved-area", color: [128, 64, 128] }];

test("ids become their class colours, opaque; 255 and unknown ids stay clear", () => {
  const ids = new Uint8ClampedArray([1, 1, 1, 255, 0, 0, 0, 255, 255, 255, 255, 255, 7, 7, 7, 255]);
  assert.deepEqual([...colourIds(ids, classes)], [128, 64, 128, 255, 0, 0, 0, 255, 0, 0, 0, 0, 0, 0, 0, 0]);
});

const levels = [{ name: "very low" }, { name: "low" }, { name: "medium" }, { name: "high" }, { name: "very high" },
  { name: "critical" }];
const taxonomy = { classes: [{ name: "unlabeled" }, { name: "paved-area" }, { name: "grass" }], levels,
  tableLevels: [0, 1, 1] };

test("the side-by-side readout says what the prediction has and what the label version makes of it", () => {
  const r = { classId: 1, level: 1, uncertain: false };
  assert.equal(formatSide(r, 2, 3, taxonomy), " · prediction → v3: class 1 paved-area → 2 grass · risk same (1 low)");
  assert.equal(formatSide(r, 0, 3, taxonomy), " · prediction → v3: class 1 paved-area → 0 unlabeled · risk 1 low → 0 very low");
  assert.equal(formatSide(r, 1, 3, taxonomy), " · prediction → v3: class same (1 paved-area) · risk same (1 low)");
  assert.equal(formatSide({ classId: 1, level: 4, uncertain: true }, 1, 2, taxonomy),
    " · prediction → v2: class same (1 paved-area) · risk uncertain, as 4 very high → 1 low");
  assert.equal(formatSide(r, 255, 3, taxonomy), " · v3: unlabelled (the prediction stays)");
  assert.equal(formatSide(null, 2, 3, taxonomy), "");
  assert.equal(formatSide(r, undefined, 3, taxonomy), "");
});
