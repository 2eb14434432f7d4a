import assert from "node:assert/strict";
import { test } from "node:test";

import { maxZoom, rasterBounds } from "../../../static/js/ortho_viewer.js";

test("the largest zoom shows the raster at full resolution, as the server's tiles (app/geo/tiles.py)", () => {
  assert.equal(maxZoom(3000, 2000), 4); // 16 tiles of 256 px cover 3000 px
  assert.equal(maxZoom(256, 100), 0);
  assert.equal(maxZoom(257, 100), 1);
  assert.equal(maxZoom(20000, 20000), 7);
});

test("the raster's bounds are its size over 2 ** max zoom, y down", () => {
  assert.deepEqual(rasterBounds(3000, 2000), [[-125, 0], [0, 187.5]]);
});
