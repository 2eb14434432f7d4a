// The label map being corrected: one SDD id per pixel (255 = unlabelled), the prediction it started from,
// and the single write chokepoint. Every change goes through a Stroke, which records the changed pixel
// indices with their old and new values; finishing it yields one undoable command. No DOM here.

export const UNLABELLED = 255;

/** A command: pixel indices, their values before and after, and the bounding box they cover. */
export function command(indices, before, after, width) {
  let x0 = Infinity, y0 = Infinity, x1 = -1, y1 = -1;
  for (let k = 0; k < indices.length; k++) {
    const i = indices[k], x = i % width, y = (i - x) / width;
    if (x < x0) x0 = x;
    if (x > x1) x1 = x;
    if (y < y0) y0 = y;
    if (y > y1) y1 = y;
  }
  return { indices, before, after, box: [x0, y0, x1 + 1, y1 + 1] };
}

/** Bytes a command holds (history bounds use it). */
export const commandBytes = (c) => c.indices.byteLength + c.before.byteLength + c.after.byteLength;

export class LabelMap {
  /**
   * @param {number} width
   * @param {number} height
   * @param {Uint8Array} prediction the model's class ids (erase-to-prediction restores these)
   * @param {Uint8Array} [base] the parent version being corrected (default: the prediction)
   */
  constructor(width, height, prediction, base = prediction) {
    if (prediction.length !== width * height || base.length !== width * height) throw new Error("size mismatch");
    this.width = width;
    this.height = height;
    this.prediction = prediction;
    this.base = base;
    this.labels = Uint8Array.from(base);
    this.edited = 0; // pixels differing from base
    this._touched = new Uint8Array((width * height + 7) >> 3);
    this._stroke = null;
    this.listeners = [];
  }

  get size() { return this.width * this.height; }

  /** Start recording one command (one drag, one fill, one wand click). */
  begin() {
    if (this._stroke) this.end();
    this._stroke = { indices: [], before: [], after: [] };
  }

  /**
   * Write `value` (a class id, or "prediction" / a Uint8Array source read at the same index) into `indices`.
   * Returns the indices that changed (for redrawing). Painting replaces: one class per pixel always.
   */
  paint(indices, value) {
    const auto = !this._stroke;
    if (auto) this.begin();
    const s = this._stroke, labels = this.labels, touched = this._touched;
    const source = value === "prediction" ? this.prediction : (typeof value === "number" ? null : value);
    const changed = [];
    for (let k = 0; k < indices.length; k++) {
      const i = indices[k];
      const v = source ? source[i] : value;
      const old = labels[i];
      if (old === v) continue;
      if (!(touched[i >> 3] & (1 << (i & 7)))) {
        touched[i >> 3] |= 1 << (i & 7);
        s.indices.push(i);
        s.before.push(old);
      }
      this._write(i, v);
      changed.push(i);
    }
    if (changed.length) this._emit(changed);
    if (auto) return { changed, command: this.end() };
    return { changed, command: null };
  }

  /** Finish the current stroke; returns its command, or null when nothing changed. */
  end() {
    const s = this._stroke;
    this._stroke = null;
    if (!s) return null;
    const touched = this._touched;
    const keep = [];
    for (let k = 0; k < s.indices.length; k++) {
      const i = s.indices[k];
      touched[i >> 3] &= ~(1 << (i & 7));
      if (this.labels[i] !== s.before[k]) keep.push(k); // painted and painted back: no change
    }
    if (!keep.length) return null;
    const indices = new Uint32Array(keep.length), before = new Uint8Array(keep.length), after = new Uint8Array(keep.length);
    keep.forEach((k, j) => {
      indices[j] = s.indices[k];
      before[j] = s.before[k];
      after[j] = this.labels[s.indices[k]];
    });
    return command(indices, before, after, this.width);
  }

  /** Apply a command backwards (undo) or forwards (redo). */
  apply(cmd, forward = true) {
    const values = forward ? cmd.after : cmd.before;
    for (let k = 0; k < cmd.indices.length; k++) this._write(cmd.indices[k], values[k]);
    this._emit(cmd.indices);
  }

  _write(i, v) {
    const base = this.base[i];
    const wasEdited = this.labels[i] !== base;
    this.labels[i] = v;
    this.edited += (v !== base) - wasEdited;
  }

  _emit(indices) {
    for (const fn of this.listeners) fn(indices);
  }

  /**
   * Rebase onto a newer parent (after a 409): pixels this session changed keep their value, all others take
   * the newer version's. Nothing is lost; history is kept (its commands stay valid for edited pixels).
   */
  rebase(newBase) {
    const mine = this.labels;
    const merged = Uint8Array.from(newBase);
    let edited = 0;
    for (let i = 0; i < mine.length; i++) {
      if (mine[i] !== this.base[i]) merged[i] = mine[i];
      edited += merged[i] !== newBase[i];
    }
    this.base = newBase;
    this.labels = merged;
    this.edited = edited;
    this._emit(null);
  }
}
