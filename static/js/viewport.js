// Zoom/pan state of the viewer and the choice of pyramid level (pure: no DOM, testable with node --test).

export const MAX_SCALE = 8; // CSS px per image px at the deepest zoom

export class Viewport {
  constructor(imageWidth, imageHeight) {
    this.width = imageWidth;
    this.height = imageHeight;
    this.scale = 1;
    this.minScale = 0.01;
    this.tx = 0;
    this.ty = 0;
  }

  /** Fit the whole image into a view of viewW x viewH CSS px, centred. */
  fit(viewW, viewH) {
    this.scale = Math.min(viewW / this.width, viewH / this.height);
    this.minScale = this.scale / 4;
    this.tx = (viewW - this.width * this.scale) / 2;
    this.ty = (viewH - this.height * this.scale) / 2;
  }

  /** Multiply the scale by factor, keeping the image point under (cx, cy) in place. */
  zoomAt(factor, cx, cy) {
    const scale = Math.min(MAX_SCALE, Math.max(this.minScale, this.scale * factor));
    const k = scale / this.scale;
    this.tx = cx - (cx - this.tx) * k;
    this.ty = cy - (cy - this.ty) * k;
    this.scale = scale;
  }

  panBy(dx, dy) {
    this.tx += dx;
    this.ty += dy;
  }

  /** View coordinates (CSS px) -> image pixel coordinates. */
  toImage(x, y) {
    return [(x - this.tx) / this.scale, (y - this.ty) / this.scale];
  }

  transform() {
    return `translate(${this.tx}px, ${this.ty}px) scale(${this.scale})`;
  }

  /** Device pixels the image's longest side covers on screen now. */
  neededSide(devicePixelRatio = 1) {
    return Math.max(this.width, this.height) * this.scale * devicePixelRatio;
  }
}

/** Smallest stored level (longest side, ascending list) covering `needed` px; Infinity = full resolution. */
export function chooseLevel(sizes, fullSide, needed) {
  const level = sizes.find((s) => s >= needed && s < fullSide);
  return level === undefined ? Infinity : level;
}
