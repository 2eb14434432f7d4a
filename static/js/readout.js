// Hover readout: class, risk level and confidence at an image point from downscaled raw-value grids (pure).

/** Value (R channel) of an RGBA grid {data, width, height} at image point (x, y) of a W x H image. */
export function sample(grid, x, y, W, H) {
  const px = Math.min(grid.width - 1, Math.max(0, Math.floor((x * grid.width) / W)));
  const py = Math.min(grid.height - 1, Math.max(0, Math.floor((y * grid.height) / H)));
  return grid.data[(py * grid.width + px) * 4];
}

/** A risk-data value 10 + L (L = 1..5) is "uncertain: treat as level L" (app/risk/decision.py UNCERTAIN_BASE). */
export const UNCERTAIN_BASE = 10;

/** {classId, className, level, levelName, uncertain, confidence} at (x, y), or null outside the image / without
 * data. The level is the risk grid's (the server's map under its decision rule) when given, else the table's;
 * on an uncertain pixel it is the level the pixel is treated as, and `uncertain` is true. */
export function readout({ classGrid, confGrid, riskGrid, tableLevels, classes, levels }, x, y, W, H) {
  if (!classGrid || x < 0 || y < 0 || x >= W || y >= H) return null;
  const classId = sample(classGrid, x, y, W, H);
  const cls = classes[classId];
  const raw = riskGrid ? sample(riskGrid, x, y, W, H) : undefined;
  const uncertain = raw > UNCERTAIN_BASE && raw < UNCERTAIN_BASE + levels.length;
  const gridLevel = uncertain ? raw - UNCERTAIN_BASE : raw;
  const level = riskGrid ? (gridLevel < levels.length ? gridLevel : undefined) : (cls ? tableLevels[classId] : undefined);
  return {
    x: Math.floor(x),
    y: Math.floor(y),
    classId,
    className: cls ? cls.name : "unlabelled",
    level,
    levelName: level === undefined ? "–" : levels[level].name,
    uncertain,
    confidence: confGrid ? sample(confGrid, x, y, W, H) / 255 : null,
  };
}

/** The readout's line; `r.edited` (the editor's correction differs from the prediction) marks the class. */
export function formatReadout(r) {
  if (!r) return "";
  const conf = r.confidence === null ? "" : ` · confidence ${(100 * r.confidence).toFixed(0)}%`;
  const edited = r.edited ? " (edited)" : ""; // the mask editor's corrected class, not the prediction's
  const risk = r.uncertain ? `uncertain, treat as risk ${r.level} ${r.levelName}` : `risk ${r.level ?? "–"} ${r.levelName}`;
  return `(${r.x}, ${r.y}) ${r.className}${edited} · ${risk}${conf}`;
}
