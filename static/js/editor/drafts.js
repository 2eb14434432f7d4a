// Autosaved drafts of the mask editor (issue 18): the unsaved label map, PNG-encoded (png.js), kept in the
// browser (IndexedDB) under the user and media with the parent version it was based on, at most every few
// seconds after a change and on page hide; a save or an explicit discard deletes it. When the editor opens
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

/** The browser's backend: one IndexedDB object store (binary PNGs are stored as they are). */
export function idbBackend(idb = globalThis.indexedDB, name = "groundrisk-drafts") {
  if (!idb) return memoryBackend();
  let db = null;
  const open = () => (db ||= new Promise((resolve, reject) => {
    const req = idb.open(name, 1);
    req.onupgradeneeded = () => req.result.createObjectStore("drafts");
    req.onsuccess = () => resolve(req.result);
    req.onerror = () => reject(req.error);
  }));
  const run = async (mode, fn) => {
    const tx = (await open()).transaction("drafts", mode);
    const req = fn(tx.objectStore("drafts"));
    return new Promise((resolve, reject) => {
      tx.oncomplete = () => resolve(req.result ?? null);
      tx.onerror = () => reject(tx.error);
      tx.onabort = () => reject(tx.error);
    });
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
    return d;
  }

  /** Store `labels` as the draft over `parent` (`parentVersion`: the head's version number, for the offer). */
  async save(labels, parent, { parentVersion = null, edited = 0 } = {}) {
    const record = { mediaId: this.mediaId, username: this.username, parent, parentVersion, edited,
      savedAt: this.now(), width: this.width, height: this.height,
      png: await this.encode(this.width, this.height, labels) };
    await this.backend.put(this.key, record);
    return record;
  }

  async clear() {
    await this.backend.delete(this.key);
  }
}

/** Throttled autosave: `changed()` after every edit stores (through `save()`) once `delay` ms have passed and
 * at most every `interval` ms; `flush()` stores a pending change now (page hide); `clear()` drops the pending
 * change and runs `discard()` after any store in flight (a save or a discard must win); while `held` (a draft
 * is being offered) nothing is stored. Every store and discard runs in order, one at a time. */
export class Autosave {
  constructor({ save, discard, delay = DRAFT_DELAY_MS, interval = DRAFT_INTERVAL_MS, now = Date.now,
    setTimer = (fn, ms) => setTimeout(fn, ms), clearTimer = (t) => clearTimeout(t) }) {
    Object.assign(this, { save, discard, delay, interval, now, setTimer, clearTimer });
    this.pending = false;
    this.held = false;
    this.timer = null;
    this.last = -Infinity;
    this.queue = Promise.resolve();
  }

  changed() {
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
    return this._enqueue(this.save);
  }

  /** Forget the pending change and delete the stored draft. */
  clear() {
    this._cancel();
    this.pending = false;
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

  _enqueue(fn) {
    this.queue = this.queue.then(() => fn()).catch((err) => { this.error = err; });
    return this.queue;
  }
}
