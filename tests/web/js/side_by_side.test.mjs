// The side-by-side pane's colouring of a label's id grid (static/js/side_by_side.js): class colours where the
// id is a class, clear where it is unlabelled (255) or unknown.
import assert from "node:assert/strict";
import { test } from "node:test";

import { colourIds } from "../../../static/js/side_by_side.js";

const classes = [{ name: "unlabeled", color: [0, 0, 0] }, { name: "paved-area", color: [128, 64, 128] }];

test("ids become their class colours, opaque; 255 and unknown ids stay clear", () => {
  const ids = new Uint8ClampedArray([1, 1, 1, 255, 0, 0, 0, 255, 255, 255, 255, 255, 7, 7, 7, 255]);
  assert.deepEqual([...colourIds(ids, classes)], [128, 64, 128, 255, 0, 0, 0, 255, 0, 0, 0, 0, 0, 0, 0, 0]);
});
