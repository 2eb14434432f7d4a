// The compare layer's colour (issue 38): changed pixels are drawn magenta, which no risk level uses, never the
// raw diff's blue (level 0's colour); unchanged pixels stay clear.
import assert from "node:assert/strict";
import { test } from "node:test";

import { HIGHLIGHT, highlightPixels } from "../../../static/js/compare.js";

const LEVEL_COLOURS = [[0, 0, 255], [0, 255, 255], [0, 255, 0], [255, 255, 0], [255, 128, 0], [255, 0, 0]];

test("changed pixels are magenta, unchanged ones transparent", () => {
  const diff = new Uint8ClampedArray([3, 1, 255, 255, 0, 0, 0, 0, 15, 3, 255, 255]); // changed, same, changed
  const out = highlightPixels(diff);
  assert.deepEqual([...out], [255, 0, 255, 255, 0, 0, 0, 0, 255, 0, 255, 255]);
  assert.ok(!LEVEL_COLOURS.some((c) => c.every((v, i) => v === HIGHLIGHT[i])));
});
