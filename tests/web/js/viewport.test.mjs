import assert from "node:assert/strict";
import { test } from "node:test";

import { chooseLevel, MAX_SCALE, Viewport } from "../../../static/js/viewport.js";

test("fit centres the image and zoomAt keeps the point under the cursor", () => {
  const vp = new Viewport(6000, 4000);
  vp.fit(1200, 900);
  assert.equal(vp.scale, 0.2);
  assert.deepEqual([vp.tx, vp.ty], [0, 50]);
  const before = vp.toImage(300, 200);
  vp.zoomAt(3, 300, 200);
  const after = vp.toImage(300, 200);
  assert.ok(Math.abs(before[0] - after[0]) < 1e-9 && Math.abs(before[1] - after[1]) < 1e-9);
  vp.zoomAt(1e6, 0, 0);
  assert.equal(vp.scale, MAX_SCALE);
  vp.zoomAt(1e-9, 0, 0);
  assert.equal(vp.scale, 0.05);
});

test("chooseLevel picks the smallest covering preview, else full resolution", () => {
  assert.equal(chooseLevel([256, 1024, 2048], 6000, 900), 1024);
  assert.equal(chooseLevel([256, 1024, 2048], 6000, 2048), 2048);
  assert.equal(chooseLevel([256, 1024, 2048], 6000, 2500), Infinity);
  assert.equal(chooseLevel([256], 300, 280), Infinity);
});
