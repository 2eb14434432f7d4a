// Model-assisted tools of the mask editor, as pure functions over typed arrays (no DOM; node --test covers
// them): the model's connected segment under a pixel (optionally grown to superpixel boundaries), the pixels a
// server mask (GrabCut) selects, the low-confidence regions of a confidence grid (the editor's 'n' where the
// server has no review regions: no stored probabilities), the image box of a server review region and the
// zoom/pan that shows a box. The editor paints what they return as one undoable command.
import { floodFill } from "./tools.js";

/** How many pixels each id of `ids` (superpixel ids, < 65536) covers. */
export function idCounts(ids) {
  const counts = new Uint32Array(65536);
  for (let i = 0; i < ids.length; i++) counts[ids[i]]++;
  return counts;
}

/**
 * The 4-connected region of the model's predicted class under (x, y) of `prediction` (class ids, width x
 * height). With `superpixels` ({ids, counts}: ids at the same size, counts = idCounts(ids)) the region grows
 * by every superpixel it covers at least `minShare` of, so its edge follows the image's boundaries.
 */
export function predictedSegment(prediction, width, height, x, y, superpixels = null, minShare = 0.5) {
  const region = floodFill(prediction, width, height, x, y);
  if (!superpixels || !region.length) return region;
  const { ids, counts } = superpixels;
  const inside = new Uint32Array(counts.length);
  const inRegion = new Uint8Array(width * height);
  for (let k = 0; k < region.length; k++) {
    inside[ids[region[k]]]++;
    inRegion[region[k]] = 1;
  }
  const grow = new Uint8Array(counts.length);
  let any = false;
  for (let id = 0; id < counts.length; id++) {
    if (inside[id] && inside[id] < counts[id] && inside[id] >= minShare * counts[id]) {
      grow[id] = 1;
      any = true;
    }
  }
  if (!any) return region;
  const out = Array.from(region);
  for (let i = 0; i < ids.length; i++) if (grow[ids[i]] && !inRegion[i]) out.push(i);
  return Uint32Array.from(out);
}

/** Indices of the pixels a grey mask selects (R channel of an RGBA buffer > 127): a GrabCut answer. */
export function maskIndices(rgba) {
  const out = [];
  for (let i = 0, n = rgba.length >> 2; i < n; i++) if (rgba[i << 2] > 127) out.push(i);
  return Uint32Array.from(out);
}

export const UNCERTAIN = {
  maxConfidence: 0.5, // a pixel is uncertain below this confidence…
  share: 0.15, // …or, when more than this share of the image is, below the confidence of that share's quantile
  minAreaShare: 0.0005, // regions smaller than this share of the grid are noise
  levelWeights: [1, 1, 1, 1, 2, 3], // area x (1 - confidence) is weighted by the risk level, towards 4-5
};

/**
 * The low-confidence regions of a confidence grid, most deserving of review first: the fallback of the editor's
 * 'n' for a prediction without stored probabilities, where the server's review (app/risk/review.py) has no
 * regions.
 *
 * `conf`: confidence x 255 per cell (gw x gh); `levels`: the prediction's risk level per cell (same grid;
 * null: unweighted). A region is a 4-connected component of cells below the threshold (UNCERTAIN); its score
 * is its area x (1 - mean confidence) x the mean of its cells' level weights. Returns [{box: [x0, y0, x1, y1]
 * (grid cells, end-exclusive), area, confidence, highRisk (share of cells at level >= 4), score}, ...] by
 * descending score.
 */
export function uncertainRegions(conf, levels, gw, gh, options = {}) {
  const o = { ...UNCERTAIN, ...options };
  const n = gw * gh;
  const hist = new Uint32Array(256);
  for (let i = 0; i < n; i++) hist[conf[i]]++;
  let below = 0, quantile = 0;
  while (quantile < 255 && below + hist[quantile] <= o.share * n) below += hist[quantile++];
  const threshold = Math.min(Math.round(o.maxConfidence * 255), quantile); // uncertain: conf < threshold
  const low = new Uint8Array(n);
  for (let i = 0; i < n; i++) low[i] = conf[i] < threshold ? 1 : 0;
  const seen = new Uint8Array(n);
  const minArea = Math.max(4, Math.round(o.minAreaShare * n));
  const out = [];
  for (let i = 0; i < n; i++) {
    if (!low[i] || seen[i]) continue;
    const x = i % gw;
    const cells = floodFill(low, gw, gh, x, (i - x) / gw, seen);
    if (cells.length < minArea) continue;
    let x0 = gw, y0 = gh, x1 = 0, y1 = 0, sumConf = 0, sumWeight = 0, high = 0;
    for (let k = 0; k < cells.length; k++) {
      const c = cells[k], cx = c % gw, cy = (c - cx) / gw;
      if (cx < x0) x0 = cx;
      if (cx >= x1) x1 = cx + 1;
      if (cy < y0) y0 = cy;
      if (cy >= y1) y1 = cy + 1;
      sumConf += conf[c];
      const lv = levels ? levels[c] : 0;
      sumWeight += o.levelWeights[lv] ?? 1; // 255 (unlabelled) and unknown levels weigh 1
      high += lv >= 4 && lv <= 5;
    }
    const area = cells.length, confidence = sumConf / area / 255;
    out.push({ box: [x0, y0, x1, y1], area, confidence, highRisk: high / area,
      score: area * (1 - confidence) * (sumWeight / area) });
  }
  return out.sort((a, b) => b.score - a.score);
}

/** The box [x0, y0, x1, y1] (image px) of a region {x, y, w, h} given in fractions of a width x height image. */
export function imageBox(region, width, height) {
  return [region.x * width, region.y * height, (region.x + region.w) * width, (region.y + region.h) * height];
}

/**
 * The viewport {scale, tx, ty} showing image box [x0, y0, x1, y1] (image px) centred in a viewW x viewH view,
 * with `pad` of the box's size around it, no deeper than maxScale and no wider than minScale.
 */
export function viewForBox(box, viewW, viewH, { pad = 0.5, maxScale = 8, minScale = 0 } = {}) {
  const [x0, y0, x1, y1] = box;
  const w = Math.max(1, x1 - x0) * (1 + pad), h = Math.max(1, y1 - y0) * (1 + pad);
  const scale = Math.max(minScale, Math.min(maxScale, viewW / w, viewH / h));
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  return { scale, tx: viewW / 2 - cx * scale, ty: viewH / 2 - cy * scale };
}
