// The editor's model-assisted tools (static/js/editor/assist.js) on small hand-made maps: the predicted
// segment under a pixel (and grown to superpixels), accepting the prediction inside a polygon as one undoable
// command, GrabCut mask pixels, the ranking of uncertain regions ('n' without stored probabilities), a server
// review region's box and the view that shows one.
import assert from "node:assert/strict";
import { test } from "node:test";

import { idCounts, imageBox, maskIndices, predictedSegment, uncertainRegions, viewForBox } from "../../../static/js/editor/assist.js";
import { History } from "../../../static/js/editor/history.js";
import { LabelMap } from "../../../static/js/editor/label_map.js";
import { polygon } from "../../../static/js/editor/tools.js";

const W = 12, H = 8;

/** Class 3 everywhere, a 4x3 block of class 9 at (2..5, 1..3) and a separate class 9 pixel at (10, 6). */
function prediction() {
  const p = new Uint8Array(W * H).fill(3);
  for (let y = 1; y <= 3; y++) for (let x = 2; x <= 5; x++) p[y * W + x] = 9;
  p[6 * W + 10] = 9;
  return p;
}

const sorted = (a) => [...a].sort((u, v) => u - v);

test("the predicted segment is the connected region of the class under the pixel, nothing else", () => {
  const seg = predictedSegment(prediction(), W, H, 3.7, 2.2);
  const want = [];
  for (let y = 1; y <= 3; y++) for (let x = 2; x <= 5; x++) want.push(y * W + x);
  assert.deepEqual(sorted(seg), want); // not the other class-9 pixel at (10, 6)
  assert.equal(predictedSegment(prediction(), W, H, 10, 6).length, 1);
  assert.equal(predictedSegment(prediction(), W, H, 0, 0).length, W * H - 13);
  assert.equal(predictedSegment(prediction(), W, H, -1, 0).length, 0);
});

test("grown to superpixels: a superpixel mostly covered joins whole, one barely touched does not", () => {
  // superpixels: columns 0-1 (id 1), 2-6 (id 2: the block covers 12 of its 40 pixels -> not grown),
  // then rows of the block's columns as id 4 where the block covers 12 of 16 (rows 0-3, columns 2-5)
  const ids = new Uint32Array(W * H);
  for (let y = 0; y < H; y++) {
    for (let x = 0; x < W; x++) ids[y * W + x] = x < 2 ? 1 : x > 6 ? 3 : (y <= 3 && x <= 5 ? 4 : 2);
  }
  const sp = { ids, counts: idCounts(ids) };
  const seg = sorted(predictedSegment(prediction(), W, H, 3, 2, sp));
  const want = [];
  for (let y = 0; y <= 3; y++) for (let x = 2; x <= 5; x++) want.push(y * W + x); // + row 0 of id 4
  assert.deepEqual(seg, want);
  assert.deepEqual(sorted(predictedSegment(prediction(), W, H, 3, 2, sp, 0.9)), sorted(predictedSegment(prediction(), W, H, 3, 2)));
});

test("taking a segment and accepting the prediction in a polygon are one command each; undo restores exactly", () => {
  const pred = prediction();
  const map = new LabelMap(W, H, pred);
  const hist = new History();
  map.begin();
  map.paint(predictedSegment(pred, W, H, 3, 2), 15);
  hist.push(map.end());
  assert.equal(map.edited, 12);
  // an annotator's stroke over most of the image, then the prediction accepted back in a polygon
  map.begin();
  map.paint(Uint32Array.from({ length: W * H }, (_, i) => i), 1);
  hist.push(map.end());
  const painted = Uint8Array.from(map.labels);
  const pts = [[1, 0.5], [7.5, 0.5], [7.5, 4.5], [1, 4.5]];
  const inside = new Set(polygon(pts, W, H));
  map.begin();
  map.paint(polygon(pts, W, H), map.prediction); // the model's class at each pixel
  const cmd = map.end();
  hist.push(cmd);
  assert.equal(hist.done.length, 3);
  for (let i = 0; i < W * H; i++) assert.equal(map.labels[i], inside.has(i) ? pred[i] : 1, `pixel ${i}`);
  assert.ok(inside.has(2 * W + 3) && !inside.has(6 * W + 10) && cmd.after.includes(9) && cmd.after.includes(3));
  hist.undo(map);
  assert.deepEqual(map.labels, painted);
  hist.undo(map);
  hist.undo(map);
  assert.deepEqual(map.labels, pred);
  assert.equal(map.edited, 0);
});

test("mask pixels: the R channel above 127", () => {
  const rgba = new Uint8Array(4 * 5);
  rgba[4] = 255;
  rgba[12] = 200;
  rgba[16] = 100;
  assert.deepEqual([...maskIndices(rgba)], [1, 3]);
});

test("uncertain regions: area x (1 - confidence), weighted towards levels 4-5; noise and confident cells left out", () => {
  const gw = 60, gh = 40, conf = new Uint8Array(gw * gh).fill(240), levels = new Uint8Array(gw * gh).fill(1);
  const block = (x0, y0, x1, y1, c, lv) => {
    for (let y = y0; y < y1; y++) for (let x = x0; x < x1; x++) { conf[y * gw + x] = c; levels[y * gw + x] = lv; }
  };
  block(2, 2, 12, 12, 100, 1); // 100 cells, conf 0.39, level 1: score 100 * 0.61 = 61
  block(20, 2, 26, 8, 100, 5); // 36 cells, level 5 (x3): 36 * 0.61 * 3 = 66 -> first
  block(30, 20, 38, 28, 20, 0); // 64 cells, conf 0.08: 64 * 0.92 = 59
  block(0, 28, 2, 30, 10, 5); // 4 cells ... kept (min area 4) but small
  conf[15 * gw + 15] = 5; // one cell: noise
  const r = uncertainRegions(conf, levels, gw, gh);
  assert.deepEqual(r.map((x) => x.box), [[20, 2, 26, 8], [2, 2, 12, 12], [30, 20, 38, 28], [0, 28, 2, 30]]);
  assert.equal(r[0].area, 36);
  assert.equal(r[0].highRisk, 1);
  assert.ok(Math.abs(r[1].score - 100 * (1 - 100 / 255)) < 1e-9);
  // without the levels the large block leads
  assert.deepEqual(uncertainRegions(conf, null, gw, gh)[0].box, [2, 2, 12, 12]);
  // a model unsure everywhere: only the least sure share of the image counts as uncertain
  const flat = new Uint8Array(gw * gh).fill(90);
  for (let y = 10; y < 20; y++) for (let x = 10; x < 20; x++) flat[y * gw + x] = 40;
  const u = uncertainRegions(flat, null, gw, gh);
  assert.equal(u.length, 1);
  assert.deepEqual(u[0].box, [10, 10, 20, 20]);
  assert.deepEqual(uncertainRegions(new Uint8Array(gw * gh).fill(250), null, gw, gh), []);
});

test("the view of a box: centred, padded, within the zoom limits", () => {
  const v = viewForBox([100, 50, 200, 150], 800, 600, { pad: 0 });
  assert.equal(v.scale, 6); // the box's height: 600 / 100
  assert.deepEqual([150 * v.scale + v.tx, 100 * v.scale + v.ty], [400, 300]);
  const wide = viewForBox([0, 0, 1000, 100], 800, 600, { pad: 0.25 });
  assert.ok(Math.abs(wide.scale - 800 / 1250) < 1e-12);
  assert.equal(viewForBox([0, 0, 1, 1], 800, 600, { maxScale: 4 }).scale, 4);
  assert.equal(viewForBox([0, 0, 10000, 10000], 800, 600, { minScale: 0.2 }).scale, 0.2);
});

test("a server review region (fractions of the image) as an image-px box", () => {
  assert.deepEqual(imageBox({ x: 0.25, y: 0.5, w: 0.5, h: 0.25, share: 0.9 }, 600, 400), [150, 200, 450, 300]);
});
