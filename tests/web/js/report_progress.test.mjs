// The report links' progress line and token query (static/js/report_progress.js).
import assert from "node:assert/strict";
import { test } from "node:test";

import { progressText, withToken } from "../../../static/js/report_progress.js";

test("the progress line says the stage, how many media are done and the seconds", () => {
  assert.equal(progressText({ done: 2, total: 12, stage: "image 3 of 12: 044.jpg", elapsed_s: 4.6 }),
    "Building the report: image 3 of 12: 044.jpg (2 of 12 done) · 5 s");
  assert.equal(progressText({ done: 0, total: 0, stage: "reading the flight", elapsed_s: 0.2 }),
    "Building the report: reading the flight · 0 s");
});

test("the token joins the report's query", () => {
  assert.equal(withToken("/api/flights/3/report.html", "a-b"), "/api/flights/3/report.html?progress=a-b");
  assert.equal(withToken("/api/flights/3/report.html?media=1&media=2", "t"),
    "/api/flights/3/report.html?media=1&media=2&progress=t");
});
