// Autosaved drafts of the mask editor (issue 18): the unsaved label map, PNG-encoded (png.js), kept in the
// browser (IndexedDB) under the user and media with the parent version it was based on, at most every few
// seconds after a change; on page hide (leaving, reloading, switching tabs) at once, raw (not encoded), the
// write issued within the event itself: an unloading page may run no later task, so an encode or a write
// still to start then would be lost. A save or an explicit discard deletes it. When the editor opens
// the media again the stored draft is offered, never applied silently: "same" when its parent is still the
// head, "older" when a newer version was saved since (restoring then carries the draft's own edits onto the
// head). No DOM here: the storage backend, the PNG codec, timers and the clock are passed in.

export const DRAFT_DELAY_MS = 1000; // after a change, wait this long before storing (a stroke in progress)
export const DRAFT_INTERVAL_MS = 3000; // and store at most this often

/** The storage key of a user's draft of a media (one draft per user and media: a newer one replaces it). */
export function draftKey(username, mediaId) {
  return `${username}/${mediaId}`;
}

/** What to offer for a stored `draft` when the editor opens media `mediaId` whose head is `parent`
 * ("label:ID" or "prediction:ID"): null (none, or another media's), "same" or "older". */
export function offerFor(draft, mediaId, parent) {
  if (!draft || String(draft.mediaId) !== String(mediaId)) return null;
  return draft.parent === parent ? "same" : "older";
}

/** Indices where `a` and `b` differ (the pixels a restore writes: one undoable command). */
export function changedIndices(a, b) {
  const out = [];
  for (let i = 0; i < a.length; i++) if (a[i] !== b[i]) out.push(i);
  return Uint32Array.from(out);
}

/** A draft made over an older version, carried onto the current map: the pixels the draft changed from its
 * own parent take the draft's value, every other pixel keeps the current one (as the editor's 409 merge). */
export function carryOver(current, draft, draftParent) {
  const out = Uint8Array.from(current);
  for (let i = 0; i < out.length; i++) if (draft[i] !== draftParent[i]) out[i] = draft[i];
  return out;
}

/** The label map of a stored draft: its raw ids (stored on page hide) or its PNG decoded by `decodePng`. */
export async function draftLabels(draft, decodePng) {
  return draft.labels ? Uint8Array.from(draft.labels) : decodePng(draft.png);
}

/** A backend in memory (tests; a browser without IndexedDB keeps drafts for the page's life only). */
export function memoryBackend() {
  const m = new Map();
  return {
    get: async (key) => m.get(key) ?? null,
    put: async (key, value) => { m.set(key, value); },
    delete: async (key) => { m.delete(key); },
    keys: async () => [...m.keys()],
  };
}

/** The browser's backend: one IndexedDB object store (binary PNGs are stored as they are). Once the database
 * is open, every call issues its request before it returns (a write on page hide must not wait a task). */
export function idbBackend(idb = globalThis.indexedDB, name = "groundrisk-drafts") {
  if (!idb) return memoryBackend();
  let db = null;
  let conn = null; // the open database, once it is
  const open = () => (db ||= new Promise((resolve, reject) => {
    const req = idb.open(name, 1);
    req.onupgradeneeded = () => req.result.createObjectStore("drafts");
    req.onsuccess = () => resolve((conn = req.result));
    req.onerror = () => reject(req.error);
  }));
  const start = (c, mode, fn) => {
    const tx = c.transaction("drafts", mode);
    const req = fn(tx.objectStore("drafts"));
    return new Promise((resolve, reject) => {
      tx.oncomplete = () => resolve(req.result ?? null);
      tx.onerror = () => reject(tx.error);
      tx.onabort = () => reject(tx.error);
    });
  };
  const run = (mode, fn) => {
    if (!conn) return open().then((c) => start(c, mode, fn));
    try {
      return start(conn, mode, fn);
    } catch (err) {
      return Promise.reject(err);
    }
  };
  return {
    get: (key) => run("readonly", (s) => s.get(key)),
    put: (key, value) => run("readwrite", (s) => s.put(value, key)).then(() => undefined),
    delete: (key) => run("readwrite", (s) => s.delete(key)).then(() => undefined),
    keys: () => run("readonly", (s) => s.getAllKeys()),
  };
}

/** One user's draft of one W x H media. `encode(W, H, labels)` gives PNG bytes (png.js encodeGrayPng). */
export class DraftStore {
  constructor(backend, { username, mediaId, width, height, encode, now = Date.now }) {
    Object.assign(this, { backend, username, mediaId, width, height, encode, now });
    this.key = draftKey(username, mediaId);
  }

  /** The stored draft {mediaId, parent, parentVersion, savedAt, edited, width, height, png}, or null (also for
   * one of another size: the media cannot have changed size, so it is not this media's). */
  async load() {
    const d = await this.backend.get(this.key);
    if (!d || d.width !== this.width || d.height !== this.height || String(d.mediaId) !== String(this.mediaId)) return null;
    if (d.labels ? d.labels.length !== this.width * this.height : !d.png) return null;
    return d;
  }

  _record(parent, parentVersion, edited) {
    return { mediaId: this.mediaId, username: this.username, parent, parentVersion, edited, savedAt: this.now(),
      width: this.width, height: this.height };
  }

  /** Store `labels` as the draft over `parent` (`parentVersion`: the head's version number, for the offer),
   * PNG-encoded; resolves to the record, or to null without storing when `stale()` says, once encoded, that a
   * newer store was made meanwhile. */
  async save(labels, parent, { parentVersion = null, edited = 0, stale = () => false } = {}) {
    const record = this._record(parent, parentVersion, edited);
    record.png = await this.encode(this.width, this.height, labels);
    if (stale()) return null;
    await this.backend.put(this.key, record);
    return record;
  }

  /** Store `labels` now (page hide): a copy of the raw ids, the write issued before this returns; resolves to
   * the record once stored. */
  saveNow(labels, parent, { parentVersion = null, edited = 0 } = {}) {
    const record = this._record(parent, parentVersion, edited);
    record.labels = Uint8Array.from(labels);
    return this.backend.put(this.key, record).then(() => record);
  }

  async clear() {
    await this.backend.delete(this.key);
  }
}

/** Throttled autosave: `changed()` after every edit stores (through `save({ stale })`) once `delay` ms have
 * passed and at most every `interval` ms; `flush()` stores a pending change soon; `flushNow()` (page hide)
 * stores, through `saveNow()` and before it returns, every change not yet stored (a pending one, or one whose
 * store is still under way) and makes the stores and discards queued before it stale: they are skipped, and
 * a `save` still encoding sees `stale()` and must not overwrite the newer draft. `clear()` drops the pending
 * change and runs `discard()` after any store in flight (a save or a discard must win); while `held` (a draft
 * is being offered) nothing is stored. Every queued store and discard runs in order, one at a time. */
export class Autosave {
  constructor({ save, discard, saveNow = null, delay = DRAFT_DELAY_MS, interval = DRAFT_INTERVAL_MS,
    now = Date.now, setTimer = (fn, ms) => setTimeout(fn, ms), clearTimer = (t) => clearTimeout(t) }) {
    Object.assign(this, { save, discard, saveNow, delay, interval, now, setTimer, clearTimer });
    this.pending = false;
    this.held = false;
    this.timer = null;
    this.last = -Infinity;
    this.queue = Promise.resolve();
    this.version = 0; // bumped by every change
    this.stored = 0; // the version the stored draft (or its absence) is known to match
    this.generation = 0; // bumped by flushNow: what was queued before it is stale
  }

  changed() {
    this.version++;
    this.pending = true;
    if (this.held || this.timer !== null) return;
    const wait = Math.max(this.delay, this.last + this.interval - this.now());
    this.timer = this.setTimer(() => { this.timer = null; this.flush(); }, wait);
  }

  /** Store a pending change now; resolves when stored. */
  flush() {
    this._cancel();
    if (!this.pending || this.held) return this.queue;
    this.pending = false;
    this.last = this.now();
    const version = this.version;
    return this._enqueue(this.save, () => { this.stored = Math.max(this.stored, version); });
  }

  /** Page hide: store what is not stored yet through `saveNow()`, whose write is issued before this returns
   * (the page may run no other task); returns its promise, or null when there was nothing to store. */
  flushNow() {
    this._cancel();
    if (!this.saveNow || this.held || this.stored === this.version) return null;
    this.pending = false;
    this.generation++;
    this.stored = this.version;
    this.last = this.now();
    try {
      return Promise.resolve(this.saveNow()).catch((err) => { this.error = err; });
    } catch (err) {
      this.error = err;
      return null;
    }
  }

  /** Forget the pending change and delete the stored draft. */
  clear() {
    this._cancel();
    this.pending = false;
    this.stored = this.version;
    return this._enqueue(this.discard);
  }

  hold() {
    this.held = true;
    this._cancel();
  }

  /** Stop holding; a change made meanwhile is stored as usual. */
  release() {
    this.held = false;
    if (this.pending) this.changed();
  }

  _cancel() {
    if (this.timer !== null) this.clearTimer(this.timer);
    this.timer = null;
  }

  _enqueue(fn, done = () => {}) {
    const generation = this.generation;
    const stale = () => this.generation !== generation;
    this.queue = this.queue.then(async () => {
      if (stale()) return; // a store on page hide came after it
      await fn({ stale });
      if (!stale()) done();
    }).catch((err) => { this.error = err; });
    return this.queue;
  }
}
