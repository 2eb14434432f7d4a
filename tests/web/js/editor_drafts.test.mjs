import assert from "node:assert/strict";
import { inflateSync } from "node:zlib";
import { test } from "node:test";

import { Autosave, carryOver, changedIndices, draftKey, draftLabels, DraftStore, memoryBackend, offerFor }
  from "../../../static/js/editor/drafts.js";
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

test("a draft stored on page hide: raw, written before saveNow returns, restored as the same map", async () => {
  const backend = memoryBackend();
  const s = store(backend);
  const labels = new Uint8Array(W * H).fill(3);
  labels[7] = 15;
  const writing = s.saveNow(labels, "label:4", { parentVersion: 2, edited: 1 });
  labels[7] = 9; // the map goes on changing: the draft keeps what it was at page hide
  assert.ok((await backend.keys()).length === 1); // issued at once, no encoding awaited
  const record = await writing;
  const draft = await s.load();
  assert.equal(draft.png, undefined);
  assert.equal(offerFor(draft, 7, "label:4"), "same");
  assert.equal(draft.edited, record.edited);
  const expected = new Uint8Array(W * H).fill(3);
  expected[7] = 15;
  assert.deepEqual(await draftLabels(draft, () => assert.fail("a raw draft needs no decoding")), expected);
  await s.save(expected, "label:4"); // the throttled store: PNG-encoded
  assert.deepEqual(await draftLabels(await s.load(), decodeGray), expected);
  await backend.put(draftKey("annotator", 7), { ...record, labels: new Uint8Array(3) });
  assert.equal(await s.load(), null); // not a map of this media's size
});

test("autosave on page hide: every change not stored yet, at once; what was queued before it is dropped", async () => {
  const c = clock();
  const log = [];
  let finishEncode;
  const a = new Autosave({
    save: async ({ stale }) => {
      log.push(`encode@${c.t}`);
      await new Promise((r) => { finishEncode = r; });
      log.push(stale() ? "stale" : `save@${c.t}`);
    },
    discard: async () => log.push(`discard@${c.t}`),
    saveNow: () => { log.push(`now@${c.t}`); return Promise.resolve(); },
    delay: 1000, interval: 3000, now: c.now, setTimer: c.setTimer, clearTimer: c.clearTimer });
  assert.equal(a.flushNow(), null); // nothing changed: nothing stored
  a.changed();
  a.flushNow(); // left within the delay: stored before flushNow returns
  assert.deepEqual(log, ["now@0"]);
  await c.advance(10_000);
  assert.deepEqual(log, ["now@0"]); // the timer is gone
  assert.equal(a.flushNow(), null); // and it stays stored
  assert.equal(log.length, 1);

  a.changed();
  await c.advance(3000); // the throttled store starts encoding...
  assert.deepEqual(log.slice(1), ["encode@13000"]);
  a.flushNow(); // ...and the page is left before it is written: stored now, the late one must not overwrite it
  assert.deepEqual(log.slice(1), ["encode@13000", "now@13000"]);
  finishEncode();
  await c.advance(0);
  assert.deepEqual(log.slice(1), ["encode@13000", "now@13000", "stale"]);

  a.changed();
  await c.advance(3000);
  finishEncode();
  await c.advance(0);
  assert.deepEqual(log.slice(4), ["encode@16000", "save@16000"]);
  assert.equal(a.flushNow(), null); // stored by the throttled store: nothing left for page hide
  assert.equal(log.length, 6);

  a.changed();
  a.changed();
  await c.advance(3000);
  a.changed(); // a change during the encode...
  a.clear(); // ...then a save (server): the discard is queued behind the encode
  a.changed(); // edited again before it ran
  a.flushNow(); // left: the newest map is stored; the queued discard must not delete it
  finishEncode();
  await c.advance(0);
  await c.advance(0);
  assert.deepEqual(log.slice(6), ["encode@19000", "now@19000", "stale"]);

  a.hold(); // a draft is offered: page hide leaves the stored one as it is
  a.changed();
  assert.equal(a.flushNow(), null);
  assert.equal(log.length, 9);
});
