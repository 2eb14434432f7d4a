// Rasterisers of the editor's tools: pixel indices of a brush segment, a polygon, a flood fill and a
// superpixel region. Pure functions over typed arrays (no DOM), so node --test covers them.

const clampInt = (v, lo, hi) => Math.max(lo, Math.min(hi, Math.floor(v)));

/** Pixels whose centre lies within `radius` of the segment (x0,y0)-(x1,y1): one drag step of a round brush. */
export function capsule(x0, y0, x1, y1, radius, width, height) {
  const r = Math.max(0.5, radius);
  const bx0 = clampInt(Math.min(x0, x1) - r, 0, width - 1), bx1 = clampInt(Math.max(x0, x1) + r, 0, width - 1);
  const by0 = clampInt(Math.min(y0, y1) - r, 0, height - 1), by1 = clampInt(Math.max(y0, y1) + r, 0, height - 1);
  if (Math.max(x0, x1) + r < 0 || Math.min(x0, x1) - r >= width || Math.max(y0, y1) + r < 0
    || Math.min(y0, y1) - r >= height) return new Uint32Array(0);
  const dx = x1 - x0, dy = y1 - y0, len2 = dx * dx + dy * dy, r2 = r * r;
  const out = new Uint32Array((bx1 - bx0 + 1) * (by1 - by0 + 1));
  let n = 0;
  for (let y = by0; y <= by1; y++) {
    const py = y + 0.5;
    for (let x = bx0; x <= bx1; x++) {
      const px = x + 0.5;
      let t = len2 ? ((px - x0) * dx + (py - y0) * dy) / len2 : 0;
      t = t < 0 ? 0 : t > 1 ? 1 : t;
      const ex = px - (x0 + t * dx), ey = py - (y0 + t * dy);
      if (ex * ex + ey * ey <= r2) out[n++] = y * width + x;
    }
  }
  return out.subarray(0, n);
}

/** Pixels whose centre is inside the polygon [[x, y], ...] (even-odd rule, scanlines). */
export function polygon(points, width, height) {
  if (points.length < 3) return new Uint32Array(0);
  const ys = points.map((p) => p[1]);
  const y0 = clampInt(Math.min(...ys), 0, height - 1), y1 = clampInt(Math.max(...ys), 0, height - 1);
  const out = [];
  for (let y = y0; y <= y1; y++) {
    const py = y + 0.5;
    const xs = [];
    for (let k = 0; k < points.length; k++) {
      const [ax, ay] = points[k], [bx, by] = points[(k + 1) % points.length];
      if ((ay <= py) !== (by <= py)) xs.push(ax + ((py - ay) * (bx - ax)) / (by - ay));
    }
    xs.sort((a, b) => a - b);
    for (let k = 0; k + 1 < xs.length; k += 2) {
      const from = Math.max(0, Math.ceil(xs[k] - 0.5)), to = Math.min(width - 1, Math.ceil(xs[k + 1] - 0.5) - 1);
      for (let x = from; x <= to; x++) out.push(y * width + x);
    }
  }
  return Uint32Array.from(out);
}

/**
 * The 4-connected region around (x, y) of pixels equal in `values` (a label map, or superpixel ids). Scanline
 * fill: linear in the region's size. `seen` (one byte per pixel, marked for the region's pixels) may be shared
 * by calls that label several regions of one map; pixels already marked are not taken again.
 */
export function floodFill(values, width, height, x, y, seen = new Uint8Array(width * height)) {
  x = Math.floor(x);
  y = Math.floor(y);
  if (x < 0 || y < 0 || x >= width || y >= height) return new Uint32Array(0);
  const target = values[y * width + x];
  const out = [];
  const stack = [x, y];
  while (stack.length) {
    const sy = stack.pop(), sx = stack.pop();
    let row = sy * width;
    if (seen[row + sx]) continue;
    let l = sx, r = sx;
    while (l > 0 && !seen[row + l - 1] && values[row + l - 1] === target) l--;
    while (r < width - 1 && !seen[row + r + 1] && values[row + r + 1] === target) r++;
    for (let xi = l; xi <= r; xi++) {
      seen[row + xi] = 1;
      out.push(row + xi);
    }
    for (const ny of [sy - 1, sy + 1]) {
      if (ny < 0 || ny >= height) continue;
      row = ny * width;
      let inRun = false;
      for (let xi = l; xi <= r; xi++) {
        const ok = !seen[row + xi] && values[row + xi] === target;
        if (ok && !inRun) stack.push(xi, ny);
        inRun = ok;
      }
    }
  }
  return Uint32Array.from(out);
}

/**
 * Superpixel ids at full resolution from the server's grid (ids = R + 256 G of an RGBA buffer of gw x gh),
 * upsampled by nearest neighbour to width x height.
 */
export function superpixelIds(rgba, gw, gh, width, height) {
  const ids = new Uint32Array(width * height);
  const xs = new Uint32Array(width);
  for (let x = 0; x < width; x++) xs[x] = Math.min(gw - 1, Math.floor(((x + 0.5) * gw) / width));
  for (let y = 0; y < height; y++) {
    const gy = Math.min(gh - 1, Math.floor(((y + 0.5) * gh) / height));
    const row = y * width, grow = gy * gw;
    for (let x = 0; x < width; x++) {
      const j = (grow + xs[x]) * 4;
      ids[row + x] = rgba[j] + 256 * rgba[j + 1];
    }
  }
  return ids;
}

/** Grey values (the R channel) of an RGBA buffer: class-id PNGs decoded by a canvas. */
export function redChannel(rgba) {
  const out = new Uint8Array(rgba.length >> 2);
  for (let i = 0; i < out.length; i++) out[i] = rgba[i << 2];
  return out;
}
