// The mask editor's GrabCut tool ('k'): drag a box; then Shift+drag marks the object, Alt+drag the background,
// and each gesture cuts again (POST /api/media/{id}/assist/grabcut, seeded by the model's probabilities). A cut
// is painted in the current class as one command; a refinement of the same box replaces the previous cut while
// that is still the last command.
import { csrfToken } from "../api.js";
import { decodeRgba } from "./canvas_view.js";
import { maskIndices } from "./assist.js";
import { setBox, setPoints } from "./overlay.js";

/** The tool for media `mediaId` (W x H), drawn on `overlay` (overlay.js's); `paint(indices)` paints the cut as
 * one command and returns it, `replace(cmd)` undoes `cmd` when it is still the last one; `message(text, cls)`
 * reports. Returns {start(e, x, y, view), move(x, y), end(x, y), drop(), dragging(), busy(), stats}; busy(): a cut
 * is in flight. */
export function createGrabCut({ mediaId, W, H, overlay, paint, replace, message }) {
  let cut = null; // {box, fg, bg, cmd}: the box being refined
  let drag = null; // {kind: box | fg | bg, start, points}
  let busy = false;
  const stats = { cutMs: undefined };
  const clampX = (v) => Math.max(0, Math.min(W, v)), clampY = (v) => Math.max(0, Math.min(H, v));
  const boxOf = (a, b) => [clampX(Math.min(a[0], b[0])), clampY(Math.min(a[1], b[1])),
    clampX(Math.max(a[0], b[0])), clampY(Math.max(a[1], b[1]))];

  function drop() {
    cut = null;
    drag = null;
    setBox(overlay.cutBox, null);
    overlay.scribble.setAttribute("visibility", "hidden");
  }

  function start(e, x, y, view) {
    view.setPointerCapture(e.pointerId);
    const kind = cut && (e.shiftKey || e.altKey) ? (e.shiftKey ? "fg" : "bg") : "box";
    drag = { kind, start: [x, y], points: [[x, y]] };
    overlay.scribble.setAttribute("class", `scribble ${kind}`);
  }

  function move(x, y) {
    if (drag.kind === "box") return setBox(overlay.cutBox, boxOf(drag.start, [x, y]));
    const [px, py] = drag.points[drag.points.length - 1];
    const steps = Math.ceil(Math.hypot(x - px, y - py) / 2); // a point every 2 image px along the drag
    for (let k = 1; k <= steps; k++) drag.points.push([px + ((x - px) * k) / steps, py + ((y - py) * k) / steps]);
    overlay.scribble.setAttribute("visibility", "visible");
    setPoints(overlay.scribble, drag.points);
  }

  function end(x, y) {
    const d = drag;
    drag = null;
    if (d.kind === "box") {
      const box = boxOf(d.start, [x, y]);
      if (box[2] - box[0] < 4 || box[3] - box[1] < 4) return setBox(overlay.cutBox, cut ? cut.box : null);
      cut = { box, fg: [], bg: [], cmd: null };
    } else {
      const [x0, y0, x1, y1] = cut.box;
      const inImage = d.points.filter(([px, py]) => px >= 0 && py >= 0 && px < W && py < H);
      const keep = d.kind === "fg" ? inImage.filter(([px, py]) => px >= x0 && py >= y0 && px < x1 && py < y1) : inImage;
      cut[d.kind] = [...cut[d.kind], ...keep].slice(-4096);
    }
    setBox(overlay.cutBox, cut.box);
    run();
  }

  /** Ask the server for the GrabCut of the current box and scribbles and paint it. */
  async function run() {
    if (busy || !cut) return;
    busy = true;
    const c = cut;
    const t = performance.now();
    message("GrabCut…");
    try {
      const res = await fetch(`/api/media/${mediaId}/assist/grabcut`, { method: "POST", body: JSON.stringify(
        { box: c.box, fg: c.fg, bg: c.bg }),
      headers: { "Content-Type": "application/json", Accept: "image/png", "X-CSRF-Token": csrfToken() } });
      if (!res.ok) {
        const body = await res.json().catch(() => null);
        throw new Error(body && typeof body.detail === "string" ? body.detail : `GrabCut: ${res.status}`);
      }
      const seed = res.headers.get("X-Assist-Seed") || "box";
      const img = await decodeRgba(await res.blob());
      if (img.width !== W || img.height !== H) throw new Error(`GrabCut mask ${img.width}x${img.height}, expected ${W}x${H}`);
      if (c.cmd) replace(c.cmd); // a refinement replaces its cut
      c.cmd = paint(maskIndices(img.data));
      stats.cutMs = performance.now() - t;
      message(`GrabCut (${seed}): Shift+drag marks more of the object, Alt+drag background`);
    } catch (err) {
      message(err.message, "error");
    } finally {
      busy = false;
    }
  }

  return { start, move, end, drop, dragging: () => Boolean(drag), busy: () => busy, stats };
}
