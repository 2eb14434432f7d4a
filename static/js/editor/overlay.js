// The mask editor's SVG overlay, in image px inside the viewer's zoomed/panned stage: the polygon being drawn,
// the brush cursor, the GrabCut box and scribble, and the review region jumped to ('n'), briefly outlined.
const SVG_NS = "http://www.w3.org/2000/svg";

/** The overlay's nodes, appended to a new <svg> (hidden until the editor opens) over a W x H image. */
export function createOverlay(W, H) {
  const svg = document.createElementNS(SVG_NS, "svg");
  svg.setAttribute("class", "layer edit-overlay");
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.setAttribute("hidden", "");
  const node = (tag, cls, hidden) => {
    const n = document.createElementNS(SVG_NS, tag);
    if (cls) n.setAttribute("class", cls);
    n.setAttribute("fill", "none");
    n.setAttribute("stroke", "#fff");
    n.setAttribute("vector-effect", "non-scaling-stroke");
    if (hidden) n.setAttribute("visibility", "hidden");
    svg.append(n);
    return n;
  };
  return { svg, polyline: node("polyline"), cursor: node("circle"),
    cutBox: node("rect", "cut-box", true), // the GrabCut box being dragged / refined
    scribble: node("polyline", "scribble", true), // a GrabCut scribble being drawn
    outline: node("rect", "uncertain-outline", true) }; // the review region jumped to ('n')
}

/** A polyline through `points` ([[x, y], ...]). */
export function setPoints(node, points) {
  node.setAttribute("points", points.map((p) => p.join(",")).join(" "));
}

/** A rect over `box` ([x0, y0, x1, y1], image px), shown; hidden when `box` is null. */
export function setBox(node, box) {
  node.setAttribute("visibility", box ? "visible" : "hidden");
  if (!box) return;
  node.setAttribute("x", box[0]);
  node.setAttribute("y", box[1]);
  node.setAttribute("width", box[2] - box[0]);
  node.setAttribute("height", box[3] - box[1]);
}
