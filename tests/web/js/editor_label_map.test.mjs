import assert from "node:assert/strict";
import { inflateSync } from "node:zlib";
import { test } from "node:test";

import { History } from "../../../static/js/editor/history.js";
import { LabelMap, UNLABELLED } from "../../../static/js/editor/label_map.js";
import { encodeGrayPng } from "../../../static/js/editor/png.js";
import { capsule, floodFill, polygon, redChannel, superpixelIds } from "../../../static/js/editor/tools.js";

const W = 20, H = 10;
const prediction = () => new Uint8Array(W * H).fill(3);

test("one stroke is one command; painting replaces; undo/redo restore exactly", () => {
  const map = new LabelMap(W, H, prediction());
  const hist = new History();
  map.begin();
  map.paint(capsule(2, 2, 8, 2, 1.5, W, H), 9);
  map.paint(capsule(8, 2, 8, 7, 1.5, W, H), 9); // overlaps the first segment: recorded once
  const cmd = map.end();
  hist.push(cmd);
  assert.equal(new Set(cmd.indices).size, cmd.indices.length);
  assert.ok(cmd.before.every((v) => v === 3) && cmd.after.every((v) => v === 9));
  assert.equal(map.edited, cmd.indices.length);
  const after1 = Uint8Array.from(map.labels);
  map.begin();
  map.paint(capsule(8, 5, 8, 5, 2, W, H), 15); // paints over class 9 and 3: one class per pixel
  hist.push(map.end());
  assert.ok(map.labels.every((v) => [3, 9, 15].includes(v)));
  hist.undo(map);
  assert.deepEqual(map.labels, after1);
  hist.undo(map);
  assert.deepEqual(map.labels, prediction());
  assert.equal(map.edited, 0);
  assert.equal(hist.undo(map), null);
  hist.redo(map);
  assert.deepEqual(map.labels, after1);
  assert.equal(map.edited, cmd.indices.length);
});

test("erase returns pixels to the prediction or to unlabelled", () => {
  const pred = prediction();
  pred[5] = 7;
  const map = new LabelMap(W, H, pred);
  const idx = Uint32Array.from([4, 5, 6]);
  map.paint(idx, 1);
  map.paint(idx, "prediction");
  assert.deepEqual([...map.labels.subarray(4, 7)], [3, 7, 3]);
  assert.equal(map.edited, 0);
  const { command } = map.paint(idx, UNLABELLED);
  assert.deepEqual([...command.after], [255, 255, 255]);
  assert.equal(map.edited, 3); // differing from the base (the prediction); the server counts changed_share
});

test("a stroke that paints pixels back to their old value yields no command", () => {
  const map = new LabelMap(W, H, prediction());
  map.begin();
  map.paint(Uint32Array.from([1, 2]), 5);
  map.paint(Uint32Array.from([1, 2]), 3);
  assert.equal(map.end(), null);
  map.begin();
  assert.equal(map.end(), null);
});

test("history is bounded by count and bytes and a new command clears redo", () => {
  const map = new LabelMap(W, H, prediction());
  const hist = new History({ maxCommands: 3 });
  for (let i = 0; i < 5; i++) hist.push(map.paint(Uint32Array.from([i]), 9).command);
  assert.equal(hist.done.length, 3);
  hist.undo(map);
  assert.ok(hist.canRedo);
  hist.push(map.paint(Uint32Array.from([10]), 9).command);
  assert.ok(!hist.canRedo);
  const small = new History({ maxBytes: 12 });
  for (let i = 0; i < 4; i++) small.push(map.paint(Uint32Array.from([50 + i]), 1).command);
  assert.equal(small.done.length, 2);
  assert.equal(small.bytes, 12);
});

test("rebase keeps this session's pixels and takes the newer parent elsewhere", () => {
  const map = new LabelMap(W, H, prediction());
  map.paint(Uint32Array.from([0, 1]), 9);
  const newer = prediction();
  newer[1] = 4;
  newer[2] = 4;
  map.rebase(newer);
  assert.deepEqual([...map.labels.subarray(0, 4)], [9, 9, 4, 3]);
  assert.equal(map.edited, 2);
});

test("brush, polygon, flood fill and superpixel rasterisers", () => {
  assert.equal(capsule(5, 5, 5, 5, 1, W, H).length, 4); // 2x2 pixel centres within r=1 of a corner point
  assert.equal(capsule(-50, -50, -40, -40, 2, W, H).length, 0);
  const square = polygon([[2, 2], [6, 2], [6, 6], [2, 6]], W, H);
  assert.equal(square.length, 16);
  const tri = polygon([[0, 0], [10, 0], [0, 10]], W, H);
  assert.ok(tri.length > 40 && tri.length < 55);
  const v = new Uint8Array(W * H);
  for (let y = 0; y < H; y++) v[y * W + 10] = 1; // a wall splits the map
  assert.equal(floodFill(v, W, H, 0, 0).length, 10 * H);
  assert.equal(floodFill(v, W, H, 10, 3).length, H);
  assert.equal(floodFill(v, W, H, 99, 0).length, 0);
  const ring = new Uint8Array(W * H).fill(1); // a ring shape needs the scanline fill to go back up
  for (let y = 2; y < 8; y++) for (let x = 2; x < 18; x++) ring[y * W + x] = 0;
  assert.equal(floodFill(ring, W, H, 0, 0).length, W * H - 16 * 6);
  const grid = new Uint8Array([1, 0, 0, 255, 2, 0, 0, 255, 3, 1, 0, 255, 4, 1, 0, 255]); // 2x2, ids 1,2,259,260
  const ids = superpixelIds(grid, 2, 2, 4, 4);
  assert.deepEqual([...ids.subarray(0, 4)], [1, 1, 2, 2]);
  assert.deepEqual([...ids.subarray(12, 16)], [259, 259, 260, 260]);
  assert.deepEqual([...redChannel(grid)], [1, 2, 3, 4]);
});

test("the PNG encoder writes a valid 8-bit grey PNG of the exact pixels", async () => {
  const px = Uint8Array.from({ length: 7 * 3 }, (_, i) => (i * 37) % 256);
  const png = await encodeGrayPng(7, 3, px);
  assert.deepEqual([...png.subarray(1, 4)], [80, 78, 71]);
  const idatLen = new DataView(png.buffer).getUint32(33);
  const raw = inflateSync(png.subarray(41, 41 + idatLen));
  for (let y = 0; y < 3; y++) {
    assert.equal(raw[y * 8], 0);
    assert.deepEqual([...raw.subarray(y * 8 + 1, y * 8 + 8)], [...px.subarray(y * 7, y * 7 + 7)]);
  }
  assert.deepEqual(await encodeGrayPng(7, 3, px), png);
});
