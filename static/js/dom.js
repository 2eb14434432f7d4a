// Tiny DOM builder: el("div", {class: "x"}, child, "text") (text is always set as text, never as HTML).

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === null || value === undefined || value === false) continue;
    if (key === "style" && typeof value === "object") Object.assign(node.style, value);
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

export function shareBar(segments, className = "share-bar") {
  return el("div", { class: className, role: "img",
    "aria-label": segments.map((s) => `level ${s.level}: ${(100 * s.share).toFixed(1)}%`).join(", ") },
  segments.map((s) => el("span", { style: { width: `${100 * s.share}%`, background: s.color },
    title: `${s.level} ${s.name}: ${(100 * s.share).toFixed(1)}%` })));
}
