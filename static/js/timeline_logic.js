// Timeline plot maths (pure: no DOM, testable with node --test): stacked risk-level shares over time as SVG
// polygons, and the mapping between plot x, time and the nearest sampled frame.

/** Time span the plot covers: the video's duration, or the frames' range when they go past it. */
export function span(frames, duration) {
  const last = frames.length ? frames[frames.length - 1].t_s : 0;
  return [0, Math.max(duration || 0, last, 1e-6)];
}

export function timeToX(t, [t0, t1], width) {
  return ((t - t0) / (t1 - t0)) * width;
}

export function xToTime(x, [t0, t1], width) {
  return t0 + (Math.min(width, Math.max(0, x)) / width) * (t1 - t0);
}

/** Position (array index) of the frame nearest to time t; -1 without frames. */
export function nearestFrame(frames, t) {
  if (!frames.length) return -1;
  let lo = 0;
  let hi = frames.length - 1;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (frames[mid].t_s < t) lo = mid + 1;
    else hi = mid;
  }
  if (lo > 0 && Math.abs(frames[lo - 1].t_s - t) <= Math.abs(frames[lo].t_s - t)) return lo - 1;
  return lo;
}

/** The share vector of a frame for `mode` ("raw" or "remembered"; remembered falls back to raw). */
export function sharesOf(frame, mode) {
  return (mode === "remembered" && frame.remembered_shares) || frame.raw_shares;
}

/**
 * One SVG polygon "points" string per risk level (0 at the bottom), stacking each frame's level shares.
 * Each frame holds its value until the next frame's time (a step plot: frames are samples, not a trend),
 * the last one for one sampling interval.
 */
export function stackedAreas(frames, mode, nLevels, width, height, tspan) {
  if (!frames.length) return Array.from({ length: nLevels }, () => "");
  const step = frames.length > 1 ? frames[1].t_s - frames[0].t_s : tspan[1] - tspan[0];
  const xs = [];
  const tops = []; // tops[k][lv]: cumulative share up to and including level lv, for frame k
  frames.forEach((f, k) => {
    const next = k + 1 < frames.length ? frames[k + 1].t_s : Math.min(tspan[1], f.t_s + step);
    xs.push([timeToX(f.t_s, tspan, width), timeToX(next, tspan, width)]);
    let acc = 0;
    tops.push(sharesOf(f, mode).slice(0, nLevels).map((s) => (acc += s)));
  });
  const y = (v) => +(height * (1 - Math.min(1, v))).toFixed(2);
  const fx = (v) => +v.toFixed(2);
  const out = [];
  for (let lv = 0; lv < nLevels; lv++) {
    const upper = [];
    const lower = [];
    frames.forEach((_, k) => {
      const hi = tops[k][lv] ?? 1;
      const lo = lv ? tops[k][lv - 1] : 0;
      upper.push(`${fx(xs[k][0])},${y(hi)}`, `${fx(xs[k][1])},${y(hi)}`);
      lower.push(`${fx(xs[k][0])},${y(lo)}`, `${fx(xs[k][1])},${y(lo)}`);
    });
    out.push([...upper, ...lower.reverse()].join(" "));
  }
  return out;
}

/** Clamp a frame position into [0, n - 1] (stepping past either end stops there). */
export function clampPosition(p, n) {
  return Math.max(0, Math.min(n - 1, p));
}
