// Bounded undo/redo of label-map commands (one command per stroke); bounded by count and by bytes.
import { commandBytes } from "./label_map.js";

export class History {
  constructor({ maxCommands = 200, maxBytes = 64 * 1024 * 1024 } = {}) {
    this.maxCommands = maxCommands;
    this.maxBytes = maxBytes;
    this.done = [];
    this.undone = [];
    this.bytes = 0;
  }

  /** Record a finished command (null is ignored); clears the redo stack; drops the oldest past the bounds. */
  push(cmd) {
    if (!cmd) return;
    this.done.push(cmd);
    this.bytes += commandBytes(cmd);
    for (const c of this.undone) this.bytes -= commandBytes(c);
    this.undone = [];
    while (this.done.length > 1 && (this.done.length > this.maxCommands || this.bytes > this.maxBytes)) {
      this.bytes -= commandBytes(this.done.shift());
    }
  }

  get canUndo() { return this.done.length > 0; }
  get canRedo() { return this.undone.length > 0; }

  undo(map) {
    const cmd = this.done.pop();
    if (!cmd) return null;
    map.apply(cmd, false);
    this.undone.push(cmd);
    return cmd;
  }

  redo(map) {
    const cmd = this.undone.pop();
    if (!cmd) return null;
    map.apply(cmd, true);
    this.done.push(cmd);
    return cmd;
  }

  clear() {
    this.done = [];
    this.undone = [];
    this.bytes = 0;
  }
}
