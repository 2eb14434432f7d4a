// The flight page's report links (issue 38): a flight's first report computes every image's maps and zones
// (seconds per image), so a click on a link marked `data-report` fetches the report with a progress token and
// polls GET /api/report-progress/{token} meanwhile ("image 3 of 12: 044.jpg", a bar, the seconds), then shows
// the HTML in the tab the click opened (or this one) and saves a PDF as a download. `progressText` is pure.
import { api } from "./api.js";

/** The progress line of a build's state {done, total, stage, elapsed_s}. */
export function progressText(s) {
  const part = s.total ? ` (${s.done} of ${s.total} done)` : "";
  return `Building the report: ${s.stage}${part} · ${Math.round(s.elapsed_s)} s`;
}

/** `url` with the query parameter progress=`token`. */
export function withToken(url, token) {
  return `${url}${url.includes("?") ? "&" : "?"}progress=${encodeURIComponent(token)}`;
}

/** Wire every a[data-report] under `root` to build its report with progress shown in #report-progress. */
export function bindReportLinks(root) {
  const box = document.getElementById("report-progress");
  if (!box) return;
  const bar = box.querySelector("progress");
  const text = box.querySelector(".report-progress-text");
  let busy = false;

  async function build(link) {
    const token = crypto.randomUUID();
    const pdf = link.dataset.report === "pdf";
    const tab = pdf ? null : window.open("", "_blank"); // opened on the click: a later one is a blocked popup
    busy = true;
    box.hidden = false;
    Object.assign(box.dataset, { state: "building", token });
    text.textContent = "Building the report…";
    bar.hidden = false;
    bar.removeAttribute("value");
    let polling = true;
    const poll = async () => {
      while (polling) {
        try {
          const s = await api(`/api/report-progress/${token}`);
          if (!polling) break;
          text.textContent = progressText(s);
          if (s.total) Object.assign(bar, { max: s.total, value: s.done });
        } catch {
          // not started yet: ask again
        }
        await new Promise((resolve) => setTimeout(resolve, 500));
      }
    };
    poll();
    try {
      const res = await fetch(withToken(link.href, token), { headers: { Accept: pdf ? "application/pdf" : "text/html" } });
      if (!res.ok) {
        const body = await res.json().catch(() => null);
        throw new Error(body && typeof body.detail === "string" ? body.detail : `${res.status} ${res.statusText}`);
      }
      const url = URL.createObjectURL(await res.blob());
      if (pdf) {
        const named = /filename="([^"]+)"/.exec(res.headers.get("Content-Disposition") || "");
        const save = Object.assign(document.createElement("a"), { href: url, download: named ? named[1] : "report.pdf" });
        save.click();
      } else if (tab) {
        tab.location.href = url;
      } else {
        location.href = url;
      }
      box.dataset.state = "done";
      text.textContent = `Report built: ${pdf ? "saved as a download" : "opened"}.`;
      bar.hidden = true;
    } catch (err) {
      if (tab) tab.close();
      box.dataset.state = "failed";
      text.textContent = `The report could not be built: ${err.message}`;
    } finally {
      polling = false;
      busy = false;
    }
  }

  root.addEventListener("click", (e) => {
    const link = e.target.closest("a[data-report]");
    if (!link || link.getAttribute("aria-disabled") === "true" || link.getAttribute("href") === "#") return;
    e.preventDefault();
    if (!busy) build(link);
  });
}
