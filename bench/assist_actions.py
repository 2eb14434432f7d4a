"""How many editor actions do the model-assisted tools save? A scripted annotator corrects real predictions in
the real editor (headless Chromium on a real server) with each tool set (``--tool-sets``): ``manual``, the
polygon tool only; ``assisted``, the model-assisted tools (``m`` segments, ``k`` GrabCut) and polygons;
``segment+polygon``, the same without GrabCut. Every key press and click is counted.

Protocol (every figure and setting goes into the JSON):

- **Server**: ``create_app`` on loopback (uvicorn, ``tests/web/conftest.py``'s ``LiveServer``) with the shipped
  default model (or ``--model``), a temporary data dir and SQLite file, an analyst who uploads and an annotator
  who corrects. The first ``--images`` stems of SDD's ``val.txt`` (or ``--stems``) are uploaded as their JPEGs,
  unchanged, into one flight and predicted by the server's worker as any upload is (no ground scale: the default
  plan).
- **Truth**: the image's SDD label (``labels/STEM.png``, ids 0..23, 0 = "unlabeled" counted like any class, as
  ``app.evaluation`` does) resized with nearest neighbour to the editor's label map (the media's size; the
  shared SDD copy is already 1500x1000, so it is the label itself).
- **Editor**: each (image, tool set) opens the image's editor in a fresh browser context (``--viewport``, default
  1400x900 CSS px, the tests' window; the image is shown fitted, never zoomed or panned: a view px is
  ``1 / scale`` label px, ``scale`` in the JSON), starting from the unedited prediction. After every command
  the labels are read back from the page (``window.groundrisk.editor.labels()``) and scored against the
  truth: pixel accuracy and class mIoU (``app.risk.metrics``).
- **Annotator** (deterministic, greedy, sees the truth): before each command it lists the commands its tool
  set allows, estimates each one's net gain (pixels it would make right minus pixels it would make wrong) and
  its cost in actions, and takes the one with the most net gain per action (ties: the larger gain); it stops at
  ``--target`` pixel accuracy (default 0.97), at ``--cap`` actions (default 300; a command that would pass the
  cap is not started) or when no command gains. A command that turns out to lose pixels (the estimate is a
  numpy raster of what the editor will do, not the editor itself) is undone with Ctrl+Z (one more action) and
  not tried again. Commands:

  - *polygon* (both tool sets): the wrong pixels (label != truth), split by true class, as 8-connected
    components; of the ``--candidates`` largest, the outer contour (``cv2.findContours``, external) simplified
    by ``cv2.approxPolyDP`` with ``--epsilon`` label px (default 3), vertices at pixel centres (at the image
    edge, on it), vertices closer than 3 view px to the previous one dropped, and from the fourth on any within
    10 view px of the first (the editor would close the polygon there). Cost: ``p`` if another tool is active,
    the class digits if another class is active (one digit for ids 0-9, two for 10-23), one click per vertex
    and Enter.
  - *segment* (``m``, assisted and segment+polygon): every 4-connected region of the model's predicted classes
    (the editor's ``predictedSegment``), plain or grown to the superpixels it covers at least half of (the
    ``#segment-grow`` box: the server's superpixels upsampled as the editor does), painted with its majority
    true class; clicked at its most interior pixel (regions with no pixel 1.5 view px from their edge are
    skipped: a click at fit zoom cannot be sure to land in them). Cost: ``m`` if needed, the class digits if
    needed, one click on the checkbox if its state must change, one click.
  - *GrabCut* (``k``, assisted, unless ``--no-grabcut``): the box of each of the 3 largest wrong components
    (at least 8x8 px) grown by 10 % of its side + 4 px; its mask is asked of ``POST
    /api/media/{id}/assist/grabcut`` (the endpoint the editor calls, so the estimate is the editor's result)
    and painted with the component's true class. Cost: ``k`` if needed, the class digits if needed, one drag.
  - ``a`` (accept the prediction in a polygon) is never useful here, since every run starts from the
    prediction: it only undoes the annotator's own edits, so it is not offered.

  All clicks land on whole CSS pixels (as a mouse gives them), and the planner works on the image points the
  editor computes from them.
- **Reported** per image and tool set: the pixel accuracy after 10, 25, 50, 100 and 200 actions (after the last
  command that finished within them), at the start and the end, and the class mIoU at the start and the end; the
  actions to first reach each of ``--milestones`` (default 0.90, 0.92, 0.95, 0.97; 0: the prediction already
  had it; None: not within the cap) and the target; commands by kind and how many were undone; pixels changed
  per action and net pixels fixed per action; wall time. The saving of a tool set at a milestone is manual
  actions / its actions to reach it, per image where both did (the prediction's own accuracy excluded).

    .venv/bin/python bench/assist_actions.py [--images 3] [--target 0.97] [--cap 300] [--epsilon 3]
        [--candidates 12] [--no-grabcut] [--json docs/bench/assist_actions.json] [--plot docs/bench/assist_actions.png]

``--plot`` needs matplotlib (installed in .venv for the other benches); without it the plot is skipped with a
message. The JSON records the CPU (``app.ml.cpu.cpu_info``).
"""

from __future__ import annotations

import argparse
import base64
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.ml.cpu import cpu_info  # noqa: E402
from app.risk.metrics import confusion_matrix, summarize  # noqa: E402
from app.risk.taxonomy import NUM_CLASSES  # noqa: E402
from bench.outputs import command_line, save  # noqa: E402

C = NUM_CLASSES
TOOL_KEYS = {"polygon": "p", "segment": "m", "grabcut": "k"}
TOOL_SETS = {"manual": ("polygon",), "assisted": ("segment", "grabcut", "polygon"),
             "segment+polygon": ("segment", "polygon")}  # assisted without GrabCut: what `m` alone is worth
CHECKPOINTS = (10, 25, 50, 100, 200)
MILESTONES = (0.90, 0.92, 0.95, 0.97)
MIN_SPACING_VIEW = 3.0  # px: a vertex this close to the previous one adds nothing
CLOSE_RADIUS_VIEW = 10.0  # px: the editor closes a polygon on a click within 8 view px of its first vertex
INTERIOR_VIEW = 1.5  # px: a segment is clicked at a pixel at least this far (in view px) from its edge
GRABCUT_TRIES = 3

READ_JS = """(which) => { const a = window.groundrisk.editor[which](); let s = '';
  for (let i = 0; i < a.length; i += 0x8000) s += String.fromCharCode.apply(null, a.subarray(i, i + 0x8000));
  return btoa(s); }"""
STATE_JS = """() => { const { viewer, editor } = window.groundrisk, v = viewer.view(), st = editor.stats();
  return { tool: editor.tool(), cls: editor.cls(), grow: document.getElementById('segment-grow').checked,
           width: viewer.width, height: viewer.height, scale: v.scale, tx: v.tx, ty: v.ty,
           fills: st.fillMs.length, cutMs: st.cutMs ?? null, cutBusy: editor.busy() }; }"""


def class_keys(cls: int) -> list[str]:
    return list(str(cls))


def pixel_accuracy(labels: np.ndarray, truth: np.ndarray) -> float:
    valid = truth < C
    return float((labels[valid] == truth[valid]).mean())


def class_miou(labels: np.ndarray, truth: np.ndarray) -> float:
    return summarize(confusion_matrix(truth, np.where(labels < C, labels, 0), C))["miou"]


# ---- the annotator's options, estimated in numpy ----------------------------------------------------------------
@dataclass
class Move:
    kind: str  # polygon | segment | grabcut
    cls: int
    gain: int  # estimated net pixels made right
    cost: int  # actions
    key: tuple  # identity (a move that lost pixels is not tried again)
    points: list = field(default_factory=list)  # view px: polygon vertices, the segment click, the box corners
    grow: bool | None = None

    @property
    def rate(self) -> float:
        return self.gain / self.cost


@dataclass
class View:
    """The editor's fitted view: image point = (view point - t) / scale; clicks land on whole view px."""

    scale: float
    tx: float
    ty: float
    width: float = 1e9  # the viewport element, CSS px: a click must land inside it
    height: float = 1e9

    def snap(self, x: float, y: float) -> tuple[int, int]:
        vx, vy = round(x * self.scale + self.tx), round(y * self.scale + self.ty)
        return min(max(vx, 0), int(self.width) - 1), min(max(vy, 0), int(self.height) - 1)

    def image(self, vx: float, vy: float) -> tuple[float, float]:
        return (vx - self.tx) / self.scale, (vy - self.ty) / self.scale


def net_gain(region: np.ndarray, cls: int, labels: np.ndarray, truth: np.ndarray) -> int:
    """Pixels of boolean ``region`` (same shape as labels) made right minus made wrong by painting ``cls``."""
    t, cur = truth[region], labels[region]
    return int(((t == cls) & (cur != cls)).sum() - ((cur == t) & (t != cls)).sum())


def fill_polygon(points: list[tuple[float, float]], shape: tuple[int, int]) -> np.ndarray:
    """The pixels a polygon of image points (pixel centres at +0.5) covers, approximately as the editor's
    ``polygon`` (cv2 also takes the pixels its edges cross)."""
    mask = np.zeros(shape, np.uint8)
    pts = np.round((np.asarray(points, np.float64) - 0.5) * 16).astype(np.int32)
    cv2.fillPoly(mask, [pts], 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


class Planner:
    """The commands a tool set offers on the current labels, with estimated net gains and costs."""

    def __init__(self, truth: np.ndarray, prediction: np.ndarray, tools: tuple[str, ...], *, epsilon: float = 3.0,
                 candidates: int = 12, superpixels: np.ndarray | None = None, grabcut=None):
        self.truth, self.tools = truth, tools
        self.h, self.w = truth.shape
        self.epsilon, self.candidates, self.grabcut = epsilon, candidates, grabcut
        self.valid = truth < C
        self.tv = np.where(self.valid, truth, C).astype(np.int64).ravel()  # C: not scored
        self.failed: set[tuple] = set()
        self.cuts: dict[tuple, np.ndarray] = {}
        if "segment" in tools:
            self._segments(prediction, superpixels)

    # segments of the prediction, plain and grown, and their true-class counts (computed once)
    def _segments(self, prediction: np.ndarray, superpixels: np.ndarray | None) -> None:
        seg = np.full(prediction.shape, -1, np.int64)
        boxes, n = [], 0
        for c in np.unique(prediction):
            k, lab, stats, _ = cv2.connectedComponentsWithStats((prediction == c).astype(np.uint8), connectivity=4)
            inside = lab > 0
            seg[inside] = lab[inside] - 1 + n
            boxes.append(stats[1:, :4])
            n += k - 1
        self.seg, self.n_seg, self.seg_boxes = seg.ravel(), n, np.concatenate(boxes)
        counts = np.bincount(self.seg * (C + 1) + self.tv, minlength=n * (C + 1)).reshape(n, C + 1)[:, :C]
        self.plain_cls, self.plain_best = counts.argmax(1), counts.max(1)
        self.grown_cls = None
        if superpixels is None:
            return
        sp = superpixels.astype(np.int64).ravel()
        nsp = int(sp.max()) + 1
        pairs, inv, size = np.unique(self.seg * nsp + sp, return_inverse=True, return_counts=True)
        p_seg, p_sp = pairs // nsp, pairs % nsp
        sp_size = np.bincount(sp, minlength=nsp)
        grow = np.flatnonzero((size >= 0.5 * sp_size[p_sp]) & (size < sp_size[p_sp]))  # as predictedSegment
        t_pair = np.bincount(inv * (C + 1) + self.tv, minlength=len(pairs) * (C + 1)).reshape(-1, C + 1)[:, :C]
        t_sp = np.bincount(sp * (C + 1) + self.tv, minlength=nsp * (C + 1)).reshape(-1, C + 1)[:, :C]
        extra = np.zeros((n, C), np.int64)
        np.add.at(extra, p_seg[grow], t_sp[p_sp[grow]] - t_pair[grow])
        grown = counts + extra
        self.grown_cls, self.grown_best = grown.argmax(1), grown.max(1)
        self.sp, self.pair_inv, self.grow_pairs, self.p_seg, self.p_sp = sp, inv, grow, p_seg, p_sp
        self.n_pairs, self.nsp = len(pairs), nsp

    def moves(self, labels: np.ndarray, state: dict, view: View) -> list[Move]:
        out: list[Move] = []
        wrong = self._wrong_components(labels)
        if "segment" in self.tools:
            out += self._segment_moves(labels, state, view)
        if "grabcut" in self.tools and self.grabcut is not None:
            out += self._grabcut_moves(labels, state, view, wrong[:GRABCUT_TRIES])
        if "polygon" in self.tools:
            out += self._polygon_moves(labels, state, view, wrong[:self.candidates])
        return [m for m in out if m.gain > 0 and m.key not in self.failed]

    def best(self, labels: np.ndarray, state: dict, view: View, budget: int) -> Move | None:
        moves = [m for m in self.moves(labels, state, view) if m.cost <= budget]
        return max(moves, key=lambda m: (m.rate, m.gain), default=None)

    def _setup_cost(self, tool: str, cls: int, state: dict) -> int:
        return (state["tool"] != tool) + (len(class_keys(cls)) if state["cls"] != cls else 0)

    def _wrong_components(self, labels: np.ndarray) -> list[tuple[int, int, tuple, np.ndarray]]:
        """(area, true class, (x, y, w, h), its mask in that box) of the largest 8-connected components of the
        wrong pixels of each true class, largest first (as many as any command considers)."""
        wrong = (labels != self.truth) & self.valid
        found, comps = [], {}
        for c in np.unique(self.truth[wrong]):
            _, lab, stats, _ = cv2.connectedComponentsWithStats((wrong & (self.truth == c)).astype(np.uint8),
                                                                connectivity=8)
            comps[int(c)] = lab
            found += [(int(s[4]), int(c), tuple(int(v) for v in s[:4]), k) for k, s in enumerate(stats[1:], 1)]
        found.sort(key=lambda t: (-t[0], t[1], t[2]))
        out = []
        for area, c, (x, y, w, h), k in found[:max(self.candidates, GRABCUT_TRIES)]:
            out.append((area, c, (x, y, w, h), (comps[c][y:y + h, x:x + w] == k).astype(np.uint8)))
        return out

    def _segment_moves(self, labels: np.ndarray, state: dict, view: View) -> list[Move]:
        correct = ((labels == self.truth) & self.valid).ravel().astype(np.float64)
        corr = np.bincount(self.seg, weights=correct, minlength=self.n_seg)
        options = [(False, self.plain_cls, self.plain_best - corr)]
        if self.grown_cls is not None:
            pair_corr = np.bincount(self.pair_inv, weights=correct, minlength=self.n_pairs)
            sp_corr = np.bincount(self.sp, weights=correct, minlength=self.nsp)
            extra = np.zeros(self.n_seg)
            g = self.grow_pairs
            np.add.at(extra, self.p_seg[g], sp_corr[self.p_sp[g]] - pair_corr[g])
            options.append((True, self.grown_cls, self.grown_best - corr - extra))
        out = []
        for grow, cls, gains in options:
            for s in np.argsort(-gains, kind="stable")[:self.candidates]:
                gain = int(round(gains[s]))
                if gain <= 0:
                    break
                click = self._interior_click(int(s), view)
                if click is None:
                    continue
                c = int(cls[s])
                cost = self._setup_cost("segment", c, state) + (state["grow"] != grow) + 1
                out.append(Move("segment", c, gain, cost, ("segment", int(s), grow), [click], grow))
        return out

    def _interior_click(self, s: int, view: View) -> tuple[int, int] | None:
        """A whole view px whose image point lies in segment ``s``, as far inside it as there is."""
        x, y, w, h = (int(v) for v in self.seg_boxes[s])
        inside = (self.seg.reshape(self.h, self.w)[y:y + h, x:x + w] == s).astype(np.uint8)
        dist = cv2.distanceTransform(np.pad(inside, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        if dist.max() * view.scale < INTERIOR_VIEW:
            return None
        iy, ix = np.unravel_index(int(dist.argmax()), dist.shape)
        vx, vy = view.snap(x + ix + 0.5, y + iy + 0.5)
        px, py = (int(np.floor(v)) for v in view.image(vx, vy))
        if not (0 <= px < self.w and 0 <= py < self.h) or self.seg[py * self.w + px] != s:
            return None
        return vx, vy

    def _polygon_moves(self, labels: np.ndarray, state: dict, view: View, comps) -> list[Move]:
        out = []
        for area, cls, (x, y, w, h), comp in comps:
            key = ("polygon", cls, x, y, w, h, area)
            contours, _ = cv2.findContours(np.pad(comp, 1), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            contour = max(contours, key=len)  # one component: one outer contour
            approx = cv2.approxPolyDP(contour, self.epsilon, True)[:, 0, :] - 1 + (x, y)  # back to image px
            vertices = self._vertices(approx, view)
            if len(vertices) < 3:
                continue
            pts = [view.image(vx, vy) for vx, vy in vertices]
            region = fill_polygon(pts, labels.shape)
            gain = net_gain(region, cls, labels, self.truth)
            cost = self._setup_cost("polygon", cls, state) + len(vertices) + 1
            out.append(Move("polygon", cls, gain, cost, key, vertices))
        return out

    def _vertices(self, approx: np.ndarray, view: View) -> list[tuple[int, int]]:
        kept: list[tuple[int, int]] = []
        for px, py in approx.tolist():
            ix = 0.0 if px <= 0 else float(self.w) if px >= self.w - 1 else px + 0.5
            iy = 0.0 if py <= 0 else float(self.h) if py >= self.h - 1 else py + 0.5
            v = view.snap(ix, iy)
            if kept and np.hypot(v[0] - kept[-1][0], v[1] - kept[-1][1]) < MIN_SPACING_VIEW:
                continue
            if len(kept) >= 3 and np.hypot(v[0] - kept[0][0], v[1] - kept[0][1]) < CLOSE_RADIUS_VIEW:
                continue
            kept.append(v)
        return kept

    def _grabcut_moves(self, labels: np.ndarray, state: dict, view: View, comps) -> list[Move]:
        out = []
        for _, cls, (x, y, w, h), _ in comps:
            if w < 8 or h < 8:
                continue
            mx, my = 0.1 * w + 4, 0.1 * h + 4
            a = view.snap(max(0.0, x - mx), max(0.0, y - my))
            b = view.snap(min(float(self.w), x + w + mx), min(float(self.h), y + h + my))
            (x0, y0), (x1, y1) = view.image(*a), view.image(*b)
            box = (max(0.0, x0), max(0.0, y0), min(float(self.w), x1), min(float(self.h), y1))
            if box == (0.0, 0.0, float(self.w), float(self.h)):
                continue
            if box not in self.cuts:
                self.cuts[box] = self.grabcut(list(box))
            mask = self.cuts[box]
            if mask is None:
                continue
            gain = net_gain(mask, cls, labels, self.truth)
            cost = self._setup_cost("grabcut", cls, state) + 1
            out.append(Move("grabcut", cls, gain, cost, ("grabcut", cls, box), [a, b]))
        return out


# ---- the editor in the page ---------------------------------------------------------------------------------
class Editor:
    """The open editor of one media in a Playwright page; every user action goes through :meth:`act`."""

    def __init__(self, page):
        self.page = page
        self.actions = 0
        self.pending_digit = 0.0  # when a class digit 0-2 was typed (the editor waits 0.7 s for a second one)
        self.box = page.locator("#viewport").bounding_box()

    def state(self) -> dict:
        return self.page.evaluate(STATE_JS)

    def view(self) -> View:
        s = self.state()
        return View(s["scale"], s["tx"], s["ty"], self.box["width"], self.box["height"])

    def read(self, which: str = "labels") -> np.ndarray:
        s = self.state()
        raw = base64.b64decode(self.page.evaluate(READ_JS, which))
        return np.frombuffer(raw, np.uint8).reshape(s["height"], s["width"]).copy()

    def act(self, n: int = 1) -> None:
        self.actions += n

    def key(self, key: str) -> None:
        self.page.keyboard.press(key)
        self.act()

    def pick(self, cls: int) -> None:
        """Type class ``cls``: one digit for 0-9, two for 10-23. After a lone 0, 1 or 2 the editor waits 0.7 s
        for a second digit, so the next class typed within that time waits it out (wall time, no action)."""
        wait = self.pending_digit + 0.75 - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        for k in class_keys(cls):
            self.key(k)
        self.pending_digit = time.monotonic() if cls < 3 else 0.0

    def click(self, vx: int, vy: int) -> None:
        self.page.mouse.click(self.box["x"] + vx, self.box["y"] + vy)
        self.act()

    def drag(self, a: tuple[int, int], b: tuple[int, int]) -> None:
        m = self.page.mouse
        m.move(self.box["x"] + a[0], self.box["y"] + a[1])
        m.down()
        m.move(self.box["x"] + b[0], self.box["y"] + b[1], steps=4)
        m.up()
        self.act()

    def setup(self, move: Move) -> None:
        s = self.state()
        if s["tool"] != move.kind:
            self.key(TOOL_KEYS[move.kind])
        if s["cls"] != move.cls:
            self.pick(move.cls)
        if move.grow is not None and s["grow"] != move.grow:
            self.page.click("#segment-grow")  # it blurs itself; the page may scroll to it
            self.act()
            self.page.evaluate("() => window.scrollTo(0, 0)")
            self.box = self.page.locator("#viewport").bounding_box()

    def run(self, move: Move) -> None:
        self.setup(move)
        before = self.state()
        if move.kind == "polygon":
            for vx, vy in move.points:
                self.click(vx, vy)
            self.key("Enter")
        elif move.kind == "segment":
            self.click(*move.points[0])
            self.page.wait_for_function(f"() => window.groundrisk.editor.stats().fillMs.length > {before['fills']}",
                                        timeout=120_000)
        else:
            self.drag(*move.points)
            self.page.wait_for_function(
                "(prev) => { const ed = window.groundrisk.editor; return !ed.busy() && ((ed.stats().cutMs ?? null)"
                " !== prev || document.querySelector('#editor-msg .error')); }", arg=before["cutMs"], timeout=120_000)

    def undo(self) -> None:
        self.page.keyboard.press("Control+z")
        self.act()


def correct(page, truth: np.ndarray, tools: tuple[str, ...], *, target: float = 0.97, cap: int = 300,
            epsilon: float = 3.0, candidates: int = 12, superpixels=None, grabcut=None,
            milestones: tuple[float, ...] = MILESTONES) -> dict:
    """Correct the prediction open in ``page``'s editor towards ``truth`` with ``tools``; the trace of commands.

    ``superpixels``: a callable (width, height) -> the editor's superpixel ids at label size (for grown segments);
    ``grabcut``: a callable (box) -> the boolean mask the server's GrabCut gives (None: no GrabCut)."""
    t0 = time.monotonic()
    editor = Editor(page)
    state = editor.state()
    if truth.shape != (state["height"], state["width"]):
        truth = cv2.resize(truth, (state["width"], state["height"]), interpolation=cv2.INTER_NEAREST)
    prediction, labels = editor.read("prediction"), editor.read()
    sp = superpixels(state["width"], state["height"]) if superpixels and "segment" in tools else None
    planner = Planner(truth, prediction, tools, epsilon=epsilon, candidates=candidates, superpixels=sp,
                      grabcut=grabcut if "grabcut" in tools else None)
    acc0, miou0 = pixel_accuracy(labels, truth), class_miou(labels, truth)
    steps = []
    acc, reached = acc0, None if acc0 < target else 0
    while reached is None:
        state, view = editor.state(), editor.view()
        move = planner.best(labels, state, view, cap - editor.actions)
        if move is None:
            break
        start = editor.actions
        editor.run(move)
        after = editor.read()
        changed = int((after != labels).sum())
        fixed = int(((after == truth) & planner.valid).sum() - ((labels == truth) & planner.valid).sum())
        undone = False
        if fixed < 0 or changed == 0:
            planner.failed.add(move.key)
            if changed:
                editor.undo()
                after = editor.read()
                undone = True
        labels = after
        acc = pixel_accuracy(labels, truth)
        steps.append({"kind": move.kind, "cls": move.cls, "grow": move.grow, "vertices": len(move.points)
                      if move.kind == "polygon" else None, "estimated_gain": move.gain, "changed": changed,
                      "fixed": 0 if undone else fixed, "undone": undone, "cost": editor.actions - start,
                      "actions": editor.actions, "accuracy": acc, "miou": class_miou(labels, truth)})
        if acc >= target:
            reached = editor.actions
    return summarise_run(steps, acc0, miou0, reached, target, cap, truth.shape, view_scale=editor.view().scale,
                         seconds=time.monotonic() - t0, milestones=milestones)


def at_actions(steps: list[dict], n: int, start: float, key: str = "accuracy") -> float:
    """The figure after the last command finished within ``n`` actions (the start if none)."""
    value = start
    for s in steps:
        if s["actions"] > n:
            break
        value = s[key]
    return value


def actions_to(steps: list[dict], accuracy: float, start: float) -> int | None:
    """Actions until the accuracy first reached ``accuracy`` (0: it started there; None: never)."""
    if start >= accuracy:
        return 0
    return next((s["actions"] for s in steps if s["accuracy"] >= accuracy), None)


def summarise_run(steps, acc0, miou0, reached, target, cap, shape, *, view_scale, seconds,
                  milestones=MILESTONES) -> dict:
    actions = steps[-1]["actions"] if steps else 0
    changed = sum(s["changed"] for s in steps if not s["undone"])
    fixed = sum(s["fixed"] for s in steps)
    kinds: dict[str, int] = {}
    for s in steps:
        kinds[s["kind"]] = kinds.get(s["kind"], 0) + 1
    return {"start": {"accuracy": acc0, "miou": miou0},
            "end": {"accuracy": steps[-1]["accuracy"] if steps else acc0,
                    "miou": steps[-1]["miou"] if steps else miou0},
            "at": {str(n): {"accuracy": at_actions(steps, n, acc0), "miou": at_actions(steps, n, miou0, "miou")}
                   for n in CHECKPOINTS},
            "target": target, "cap": cap, "actions_to_target": reached,
            "actions_to": {f"{m:.2f}": actions_to(steps, m, acc0) for m in milestones if m <= target},
            "actions": actions, "commands": kinds,
            "undone": sum(s["undone"] for s in steps),
            "changed_per_action": changed / actions if actions else 0.0,
            "fixed_per_action": fixed / actions if actions else 0.0,
            "label_size": [shape[1], shape[0]], "view_scale": view_scale, "seconds": seconds, "steps": steps}


# ---- the server side helpers the annotator uses ---------------------------------------------------------------
def assist_calls(http, media_id: int):
    """(superpixels, grabcut) callables for :func:`correct`, over an httpx client of someone who may label."""

    def superpixels(width: int, height: int) -> np.ndarray:
        from app.ml.superpixels import decode_ids

        r = http.get(f"/api/media/{media_id}/superpixels.png")
        r.raise_for_status()
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        grid = decode_ids(rgb)  # upsampled as the editor's superpixelIds does (nearest, pixel centres)
        gh, gw = grid.shape
        xs = np.minimum(gw - 1, ((np.arange(width) + 0.5) * gw / width).astype(np.int64))
        ys = np.minimum(gh - 1, ((np.arange(height) + 0.5) * gh / height).astype(np.int64))
        return grid[ys[:, None], xs[None, :]]

    def grabcut(box: list[float]) -> np.ndarray | None:
        r = http.post(f"/api/media/{media_id}/assist/grabcut", json={"box": box})
        if r.status_code != 200:
            return None
        return cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED) > 127

    return superpixels, grabcut


# ---- the whole bench ----------------------------------------------------------------------------------------
def _server(tmp: Path, model: Path):
    """A migrated installation in ``tmp`` (analyst + annotator, with API tokens) and its LiveServer."""
    from app.config import Settings
    from app.db import make_engine, make_session_factory, upgrade
    from app.services import accounts
    from tests.web.conftest import PASSWORDS, LiveServer

    settings = Settings.from_env(env={}, data_dir=tmp, model=model)
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    tokens = {}
    with make_session_factory(engine)() as session:
        for role in ("analyst", "annotator"):
            user = accounts.create_user(session, username=role, role=role, password=PASSWORDS[role], actor="bench")
            tokens[role] = accounts.create_token(session, user=user, name="bench", actor="bench")
    engine.dispose()
    return LiveServer(settings), tokens


def run(args) -> dict:
    import httpx
    from playwright.sync_api import sync_playwright

    from app.ml.model_card import load_card
    from app.ml.shipped import resolve_model
    from tests.web.conftest import wait_job
    from tests.web.test_browser import ARGS, CHROMIUM, log_in
    from tests.web.test_labels_browser import _open_editor

    data = Path(args.data)
    stems = args.stems or (data / "val.txt").read_text().split()[:args.images]
    model = resolve_model(args.model)
    card = load_card(model)
    vw, vh = (int(v) for v in args.viewport.split("x"))
    results = []
    t_all = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="assist-actions-") as tmp:
        server, tokens = _server(Path(tmp), model)
        with server, httpx.Client(base_url=server.url, timeout=300) as http, sync_playwright() as p:
            auth = {r: {"Authorization": f"Bearer {t}"} for r, t in tokens.items()}
            flight = http.post("/api/flights", json={"name": "assist actions"}, headers=auth["analyst"]).json()["id"]
            media = {}
            for stem in stems:
                jpg = (data / "images" / f"{stem}.jpg").read_bytes()
                t = time.monotonic()
                (item,) = http.post(f"/api/flights/{flight}/media", headers=auth["analyst"],
                                    files=[("files", (f"{stem}.jpg", jpg, "image/jpeg"))]).json()
                job = wait_job(lambda path: http.get(path, headers=auth["analyst"]), item["prediction"]["job"]["id"],
                               timeout=600)
                if job["status"] != "done":
                    raise RuntimeError(f"{stem}: prediction failed: {job}")
                media[stem] = item["id"]
                print(f"{stem}: uploaded and predicted in {time.monotonic() - t:.1f} s", flush=True)
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            http.headers.update(auth["annotator"])
            for stem in stems:
                truth = cv2.imread(str(data / "labels" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
                superpixels, grabcut = assist_calls(http, media[stem])
                row = {"stem": stem, "media_id": media[stem], "runs": {}}
                for name in args.tool_sets:
                    tools = tuple(t for t in TOOL_SETS[name] if t != "grabcut" or args.grabcut)
                    context = browser.new_context(viewport={"width": vw, "height": vh}, base_url=server.url)
                    page = context.new_page()
                    log_in(page, "annotator")
                    _open_editor(page, media[stem])
                    r = correct(page, truth, tools, target=args.target, cap=args.cap, epsilon=args.epsilon,
                                candidates=args.candidates, superpixels=superpixels, grabcut=grabcut,
                                milestones=tuple(args.milestones))
                    context.close()
                    r["tools"] = list(tools)
                    row["runs"][name] = r
                    print(_line(stem, name, r), flush=True)
                row["saving"] = saving(row)
                results.append(row)
            browser.close()
    result = {"protocol": "bench/assist_actions.py docstring", "data": str(data), "cpu": cpu_info(),
              "model": {"file": model.name, "name": card.name, "version": card.version, "sha256": card.sha256},
              "settings": {"images": len(stems), "stems": stems, "target_accuracy": args.target, "cap": args.cap,
                           "milestones": args.milestones, "checkpoints": list(CHECKPOINTS),
                           "epsilon_px": args.epsilon, "candidates": args.candidates, "grabcut": args.grabcut,
                           "viewport": [vw, vh], "tool_sets": {n: list(TOOL_SETS[n]) for n in args.tool_sets}},
              "wall_minutes": (time.monotonic() - t_all) / 60, "images": results}
    print_table(result)
    return result


def saving(row: dict) -> dict[str, dict[str, float | None]]:
    """Per other tool set and milestone: manual actions / that set's actions to reach it (None where either did
    not, or the prediction already had it)."""
    runs = row["runs"]
    if "manual" not in runs:
        return {}
    out = {}
    for name, r in runs.items():
        if name != "manual":
            out[name] = {m: manual / r["actions_to"][m] if manual and r["actions_to"].get(m) else None
                         for m, manual in runs["manual"]["actions_to"].items()}
    return out


def _n(x: int | None, cap: int) -> str:
    return f"{x:5d}" if x is not None else f" >{cap:<3d}"


def _line(stem: str, name: str, r: dict) -> str:
    at = r["at"]
    return (f"{stem:6s} {name:15s} {r['start']['accuracy']:.4f} "
            + " ".join(f"{at[str(n)]['accuracy']:.4f}" for n in CHECKPOINTS)
            + f" {r['end']['accuracy']:.4f} {r['start']['miou']:.3f}->{r['end']['miou']:.3f} {r['actions']:5d}"
            + f" {r['changed_per_action']:7.0f} {r['fixed_per_action']:7.0f}  "
            + ", ".join(f"{k} {v}" for k, v in r["commands"].items()) + f" ({r['undone']} undone)"
            + f"  {r['seconds']:.0f} s")


def print_table(result: dict) -> None:
    st = result["settings"]
    print(f"\nstop at pixel accuracy {st['target_accuracy']} or {st['cap']} actions; polygon epsilon "
          f"{st['epsilon_px']} px ({result['cpu']['model']})")
    print("stem   tools           start  " + " ".join(f"@{n:<5d}" for n in CHECKPOINTS)
          + " end    mIoU         actions px/act fixed/act commands")
    for row in result["images"]:
        for name, r in row["runs"].items():
            print(_line(row["stem"], name, r))
    print("\nactions to reach a pixel accuracy (manual / other tool set = saving)")
    for row in result["images"]:
        runs = row["runs"]
        for name, savings in row["saving"].items():
            cells = []
            for m, sv in savings.items():
                man, other = runs["manual"]["actions_to"][m], runs[name]["actions_to"][m]
                cells.append(f"{m}: {_n(man, st['cap']).strip()} / {_n(other, st['cap']).strip()}"
                             + (f" = {sv:.1f}x" if sv else ""))
            print(f"{row['stem']:6s} {name:16s} " + "; ".join(cells))


def plot(result: dict, path: Path) -> Path | None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("matplotlib is not installed: no plot")
        return None
    from app.risk.plots import _save, pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, row in enumerate(result["images"]):
        colour = f"C{i}"
        for name, r in row["runs"].items():
            xs = [0] + [s["actions"] for s in r["steps"]]
            ys = [r["start"]["accuracy"]] + [s["accuracy"] for s in r["steps"]]
            ax.step(xs, ys, where="post", color=colour, ls={"manual": "--", "assisted": "-"}.get(name, ":"),
                    label=f"{row['stem']} {name}")
    ax.axhline(result["settings"]["target_accuracy"], color="grey", lw=0.8)
    ax.set_xlabel("editor actions (key presses and clicks)")
    ax.set_ylabel("pixel accuracy vs SDD label")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"scripted corrections, {result['model']['name']} v{result['model']['version']} "
                 f"({result['cpu']['model']})", fontsize=8)
    return _save(plt, fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "sdd"))
    ap.add_argument("--model", help="ONNX model the server runs (default: the shipped one)")
    ap.add_argument("--images", type=int, default=3, help="the first N val.txt stems")
    ap.add_argument("--stems", nargs="+", help="these stems instead")
    ap.add_argument("--target", type=float, default=0.97, help="pixel accuracy at which the annotator stops")
    ap.add_argument("--milestones", type=float, nargs="+", default=list(MILESTONES),
                    help="report the actions to reach each of these pixel accuracies (those <= --target)")
    ap.add_argument("--cap", type=int, default=300, help="actions at most per image and tool set")
    ap.add_argument("--epsilon", type=float, default=3.0, help="cv2.approxPolyDP epsilon of the polygons (label px)")
    ap.add_argument("--candidates", type=int, default=12, help="wrong components / segments considered per command")
    ap.add_argument("--grabcut", action=argparse.BooleanOptionalAction, default=True,
                    help="the assisted tool set includes GrabCut boxes")
    ap.add_argument("--tool-sets", nargs="+", choices=tuple(TOOL_SETS), default=list(TOOL_SETS))
    ap.add_argument("--viewport", default="1400x900", help="browser window, CSS px")
    ap.add_argument("--json")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    save(run(args), args.json, args.plot, plot, command=command_line(__file__, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
