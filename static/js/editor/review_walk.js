// The mask editor's walk over the regions most worth a look ('n', Shift+N back): the server's review regions
// (the media JSON's `review`, app/risk/review.py) in its order, one ranking with the gallery's review priority
// and the viewer's region buttons; where the server scored no probabilities, the low-confidence regions of the
// prediction's confidence map (assist.js uncertainRegions). Each step zooms the viewer onto the region and
// outlines it briefly.
import { pct } from "../format.js";
import { imageBox, uncertainRegions } from "./assist.js";
import { decodeRgba } from "./canvas_view.js";
import { setBox } from "./overlay.js";
import { redChannel } from "./tools.js";

/** `next(step)` for the editor of media `mediaId` (W x H) in `viewer` (viewer.js's interface): `root` gets
 * data-uncertain ("i/n") and data-uncertain-source, `outline` (an overlay rect) the region, `message(text,
 * cls)` the summary; `predictionId()` is the prediction the editor loaded. */
export function createReviewWalk({ viewer, root, mediaId, W, H, outline, message, predictionId }) {
  let confidence = null; // the fallback regions, fetched once
  let at = -1;
  let timer = 0;

  /** The low-confidence regions of the confidence map weighted by its risk levels, as image-px boxes. */
  function confidenceRegions() {
    if (!confidence) {
      confidence = (async () => {
        const { table, rule } = viewer.risk();
        const q = `size=1024&p=${predictionId()}&source=prediction`;
        const [conf, risk] = await Promise.all([decodeRgba(`/api/media/${mediaId}/data/confidence.png?${q}`),
          decodeRgba(`/api/media/${mediaId}/data/risk.png?${q}&table=${table.id}&rule=${rule}&buffers=none`)]);
        const same = risk.width === conf.width && risk.height === conf.height;
        const regions = uncertainRegions(redChannel(conf.data), same ? redChannel(risk.data) : null, conf.width, conf.height);
        const fx = W / conf.width, fy = H / conf.height;
        return regions.map((r) => ({ ...r, box: [r.box[0] * fx, r.box[1] * fy, r.box[2] * fx, r.box[3] * fy] }));
      })().catch((err) => {
        confidence = null;
        throw err;
      });
    }
    return confidence;
  }

  /**
   * What 'n' walks, most worth a look first: {source, regions: [{box (image px), summary}]}. `review` scores the
   * media's latest prediction, the one the editor loaded (a video frame may get a newer one from another run
   * while the editor is open: then null, there being no review of an older prediction to fetch).
   */
  async function reviewRegions() {
    const media = viewer.media();
    if (media.prediction.id !== predictionId()) return null;
    const review = media.review;
    if (review?.basis === "probabilities") {
      return { source: "review", regions: review.regions.map((g) => ({ box: imageBox(g, W, H),
        summary: `${pct(g.share, 0)} of the review priority`
          + (g.confidence != null ? `, mean confidence ${pct(g.confidence, 0)}` : "")
          + (g.high_share ? `, ${pct(g.high_share, 0)} at risk level 4-5` : "") })) };
    }
    return { source: "confidence", regions: (await confidenceRegions()).map((r) => ({ box: r.box,
      summary: `mean confidence ${pct(r.confidence)}` + (r.highRisk ? `, ${pct(r.highRisk)} at risk level 4-5` : "")
        + " (the confidence map: no stored probabilities for a review priority)" })) };
  }

  async function next(step) {
    let found;
    try {
      found = await reviewRegions();
    } catch (err) {
      return message(err.message, "error");
    }
    if (!found) return message("a newer prediction of this media arrived: reload the page to review it", "error");
    const { source, regions } = found;
    if (!regions.length) {
      return message(source === "review" ? "no region of high review priority in this image"
        : "no low-confidence region in this image");
    }
    at = (at + step + regions.length) % regions.length;
    const r = regions[at];
    viewer.showBox(r.box);
    setBox(outline, r.box);
    clearTimeout(timer);
    timer = setTimeout(() => setBox(outline, null), 1500);
    root.dataset.uncertain = `${at + 1}/${regions.length}`;
    root.dataset.uncertainSource = source;
    message(`${source === "review" ? "review region" : "low-confidence region"} ${at + 1} of `
      + `${regions.length}: ${r.summary}`);
  }

  return { next };
}
