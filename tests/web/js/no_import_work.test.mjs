// Page modules do no work at import time (docs/frontend.md): node has no DOM, so a module that touched the page
// while being imported would throw here. Each exports the function its page's entry calls.
import assert from "node:assert/strict";
import { test } from "node:test";

const EXPORTS = { "viewer.js": "createViewer", "editor/editor.js": "createEditor", "zones.js": "bindZones",
  "editor/models_panel.js": "bindModelsPanel", "index_page.js": "bindNewFlight", "models_page.js": "startModelsPage",
  "models_retrain.js": "bindRetrainCard", "regulator_page.js": "bindVerifier", "risk_tables_page.js": "startRiskTables",
  "account_page.js": "startAccountPage", "flight_page.js": "startFlightPage", "inbox_page.js": "bindDraftSubmit",
  "timeline_page.js": "startTimeline", "report_progress.js": "bindReportLinks",
  "flight_map.js": "startFlightMap" };

for (const [path, name] of Object.entries(EXPORTS)) {
  test(`${path} imports without a page and exports ${name}`, async () => {
    assert.equal(globalThis.document, undefined);
    const mod = await import(`../../../static/js/${path}`);
    assert.equal(typeof mod[name], "function");
  });
}

test("the zones card's texts say the scale with every metre figure", async () => {
  const { metric, reasonText } = await import("../../../static/js/zones.js");
  assert.equal(metric(16, null, null), "16 px (no ground scale)");
  const scale = { label: "0.75 cm/px (flight)" };
  assert.equal(metric(160, 1.2, scale), "1.20 m (160 px) @ 0.75 cm/px (flight)");
  assert.equal(reasonText({ kind: "hazard", name: "person", level: 5, distance_px: 160, distance_m: 1.2 }, scale),
    "nearest person (level 5): 1.20 m (160 px) @ 0.75 cm/px (flight)");
});
