import assert from "node:assert/strict";
import { inflateSync } from "node:zlib";
import { test } from "node:test";

import { Autosave, carryOver, changedIndices, draftKey, DraftStore, memoryBackend, offerFor } from "../../../static/js/editor/drafts.js";
import { encodeGrayPng } from "../../../static/js/editor/png.js";
import { countChanged, diffAt, formatDiff } from "../../../static/js/compare.js";

const W = 6, H = 4;

/** The ids of one of png.js's PNGs (one IDAT, filter 0 on every row). */
function decodeGray(png) {
  const len = new DataView(png.buffer, png.byteOffset).getUint32(33);
  const raw = inflateSync(png.subarray(41, 41 + len));
  const out = new Uint8Array(W * H);
  for (let y = 0; y < H; y++) out.set(raw.subarray(y * (W + 1) + 1, (y + 1) * (W + 1)), y * W);
  return out;
}

function store(backend, mediaId = 7, username = "annotator") {
  let t = 1000;
  return new DraftStore(backend, { username, mediaId, width: W, height: H, encode: encodeGrayPng, now: () => t++ });
}

test("a draft is offered only for its media: same parent, or an older one", async () => {
  const backend = memoryBackend();
  const labels = new Uint8Array(W * H).fill(3);
  labels[5] = 15;
  const saved = await store(backend).save(labels, "label:4", { parentVersion: 2, edited: 1 });
  assert.equal(saved.savedAt, 1000);
  const draft = await store(backend).load();
  assert.deepEqual(decodeGray(draft.png), labels); // the compact form decodes to exactly the painted pixels
  assert.equal(offerFor(draft, 7, "label:4"), "same");
  assert.equal(offerFor(draft, "7", "label:9"), "older"); // someone saved v3 since
  assert.equal(offerFor(draft, 8, "label:4"), null);
  assert.equal(offerFor(null, 7, "label:4"), null);
  assert.equal(await store(backend, 8).load(), null); // another media has none
  assert.equal(await store(backend, 7, "analyst").load(), null); // nor another user of this browser
  assert.deepEqual(await backend.keys(), [draftKey("annotator", 7)]);
  const other = new DraftStore(backend, { username: "annotator", mediaId: 7, width: W + 1, height: H, encode: encodeGrayPng });
  assert.equal(await other.load(), null); // not of this media's size
});

test("save and discard delete the draft", async () => {
  const backend = memoryBackend();
  const s = store(backend);
  await s.save(new Uint8Array(W * H), "prediction:1");
  assert.ok(await s.load());
  await s.clear();
  assert.equal(await s.load(), null);
});

test("restoring: the changed pixels, and an older draft's own edits carried onto the head", () => {
  const parent = new Uint8Array([3, 3, 3, 3, 3, 3]);
  const draft = new Uint8Array([3, 15, 15, 3, 3, 3]); // painted pixels 1 and 2 over its parent
  const head = new Uint8Array([9, 9, 3, 3, 3, 2]); // the newer version changed 0, 1 and 5
  assert.deepEqual([...changedIndices(parent, draft)], [1, 2]);
  assert.deepEqual([...carryOver(head, draft, parent)], [9, 15, 15, 3, 3, 2]);
});

function clock() {
  const c = { t: 0, timers: [] };
  c.now = () => c.t;
  c.setTimer = (fn, ms) => { const timer = { at: c.t + ms, fn }; c.timers.push(timer); return timer; };
  c.clearTimer = (timer) => { c.timers = c.timers.filter((x) => x !== timer); };
  c.advance = async (ms) => {
    c.t += ms;
    for (const timer of c.timers.filter((x) => x.at <= c.t)) { c.clearTimer(timer); timer.fn(); }
    await new Promise((r) => setImmediate(r));
  };
  return c;
}

test("autosave: throttled after changes, flushed on page hide, held during an offer, cleared on save", async () => {
  const c = clock();
  const log = [];
  const a = new Autosave({ save: async () => log.push(`save@${c.t}`), discard: async () => log.push(`discard@${c.t}`),
    delay: 1000, interval: 3000, now: c.now, setTimer: c.setTimer, clearTimer: c.clearTimer });
  a.changed();
  a.changed();
  await c.advance(999);
  assert.deepEqual(log, []);
  await c.advance(1);
  assert.deepEqual(log, ["save@1000"]);
  a.changed(); // at most every 3 s
  await c.advance(1000);
  assert.deepEqual(log, ["save@1000"]);
  await c.advance(2000);
  assert.deepEqual(log, ["save@1000", "save@4000"]);
  a.changed();
  await a.flush(); // page hide: now
  assert.deepEqual(log.at(-1), "save@4000");
  assert.equal(log.length, 3);
  await a.flush(); // nothing pending: nothing stored
  assert.equal(log.length, 3);
  a.hold(); // a draft is offered: the stored one stays
  a.changed();
  await c.advance(10_000);
  assert.equal(log.length, 3);
  a.release();
  await c.advance(1000);
  assert.equal(log.length, 4);
  a.changed();
  await a.clear(); // saved: the pending change is dropped and the draft deleted
  await c.advance(10_000);
  assert.deepEqual(log.slice(4), ["discard@15000"]);
});

test("compare: the diff grid's changed pixels and the readout's from / to classes", () => {
  const classes = [{ id: 0, name: "paved" }, { id: 1, name: "dirt" }];
  const data = new Uint8ClampedArray(2 * 1 * 4);
  data.set([0, 1, 255, 255], 4); // pixel (1, 0): prediction 0, label 1
  const grid = { data, width: 2, height: 1 };
  assert.equal(countChanged(data), 1);
  assert.equal(diffAt(grid, 0.5, 0.5, 2, 1), null);
  assert.deepEqual(diffAt(grid, 1.2, 0.5, 2, 1), { before: 0, after: 1 });
  assert.equal(diffAt(grid, 2, 0, 2, 1), null);
  assert.equal(formatDiff({ before: 0, after: 255 }, classes), " · changed: 0 paved → unlabelled");
  assert.equal(formatDiff(null, classes), " · unchanged");
});
