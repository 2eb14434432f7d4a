// Draws a label map into a W x H canvas laid over the image (inside the viewer's zoomed/panned stage):
// only the changed pixels are recoloured and only their bounding box is copied to the canvas, once a frame.

export function paletteU32(classes) {
  const pal = new Uint32Array(256); // 255 (unlabelled) and unknown ids stay transparent
  for (const c of classes) {
    const [r, g, b] = c.color;
    pal[c.id] = ((255 << 24) | (b << 16) | (g << 8) | r) >>> 0;
  }
  return pal;
}

export class CanvasView {
  constructor(canvas, width, height, palette) {
    canvas.width = width;
    canvas.height = height;
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.width = width;
    this.height = height;
    this.palette = palette;
    this.image = this.ctx.createImageData(width, height);
    this.px = new Uint32Array(this.image.data.buffer);
    this.source = null;
    this.dirty = null;
    this.frame = 0;
    this.flushMs = [];
  }

  /** Show `values` (the labels or the prediction) in full. */
  show(values) {
    this.source = values;
    const px = this.px, pal = this.palette;
    for (let i = 0; i < values.length; i++) px[i] = pal[values[i]];
    this.mark(0, 0, this.width, this.height);
  }

  /** Recolour the pixels at `indices` (null = everything) from the current source. */
  update(indices) {
    if (!this.source) return;
    if (indices === null) return this.show(this.source);
    const px = this.px, pal = this.palette, src = this.source, w = this.width;
    let x0 = w, y0 = this.height, x1 = -1, y1 = -1;
    for (let k = 0; k < indices.length; k++) {
      const i = indices[k];
      px[i] = pal[src[i]];
      const x = i % w, y = (i - x) / w;
      if (x < x0) x0 = x;
      if (x > x1) x1 = x;
      if (y < y0) y0 = y;
      if (y > y1) y1 = y;
    }
    if (x1 >= 0) this.mark(x0, y0, x1 + 1, y1 + 1);
  }

  mark(x0, y0, x1, y1) {
    const d = this.dirty;
    this.dirty = d ? [Math.min(d[0], x0), Math.min(d[1], y0), Math.max(d[2], x1), Math.max(d[3], y1)] : [x0, y0, x1, y1];
    if (!this.frame) this.frame = requestAnimationFrame(() => this.flush());
  }

  flush() {
    this.frame = 0;
    const d = this.dirty;
    this.dirty = null;
    if (!d) return;
    const t = performance.now();
    this.ctx.putImageData(this.image, 0, 0, d[0], d[1], d[2] - d[0], d[3] - d[1]);
    this.flushMs.push(performance.now() - t);
  }
}

/** Decode a PNG (class ids, or superpixel ids as RGB; a URL, or a Blob already fetched) into its RGBA bytes
 * without colour management. */
export async function decodeRgba(source) {
  let blob = source;
  if (typeof source === "string") {
    const res = await fetch(source);
    if (!res.ok) throw new Error(`${source}: ${res.status}`);
    blob = await res.blob();
  }
  const bitmap = await createImageBitmap(blob, { colorSpaceConversion: "none", premultiplyAlpha: "none" });
  const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
  const ctx = canvas.getContext("2d", { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  return { width: bitmap.width, height: bitmap.height, data: ctx.getImageData(0, 0, bitmap.width, bitmap.height).data };
}
