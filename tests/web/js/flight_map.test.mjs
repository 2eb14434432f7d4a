import assert from "node:assert/strict";
import { test } from "node:test";

import { domainText, levelColour, objectLines, volumeText } from "../../../static/js/flight_map.js";

const levels = [{ level: 0, color: [0, 0, 255] }, { level: 5, color: [230, 40, 40] }];

test("footprints take their max level's colour, grey when not predicted", () => {
  assert.equal(levelColour(5, levels), "rgb(230, 40, 40)");
  assert.equal(levelColour(null, levels), "rgb(128, 128, 128)");
  assert.equal(levelColour(3, levels), "rgb(128, 128, 128)");
});

test("the volume's coverage is said, and its absence too", () => {
  assert.match(volumeText(null, 0), /^No operational volume/);
  const v = { filename: "buffer.kml", covered_share: 0.375, covered_m2: 1500, area_m2: 4000, points_inside: 1 };
  assert.equal(volumeText(v, 3), "Operational volume buffer.kml: 37.5 % seen by the imagery (1500 of 4000 m²); " +
    "not seen: 2500 m², shown in grey. 1 of 3 landing zones inside.");
});

test("a footprint's domain check: a warning outside, the summary inside, nothing unchecked", () => {
  assert.equal(domainText({ in_domain: false, summary: "outside the validated domain: GSD 10 cm/px outside the " +
    "validated range" }), "Warning: outside the validated domain: GSD 10 cm/px outside the validated range");
  assert.equal(domainText({ in_domain: true, summary: "within the validated domain" }), "within the validated domain");
  assert.equal(domainText({ in_domain: null, summary: "validated domain not checked" }), "");
  assert.equal(domainText(null), "");
});

test("a probable object's popup: class and level, expected count or why none, areas, which map", () => {
  const person = { object: "person", class: "person", level: 5, pixels: 128, area_m2: 2.916, mean_p: 0.9,
    expected: { expected: 1.234, low: 0.5, high: 2.0 }, count_note: null, map: "prediction" };
  assert.deepEqual(objectLines(person), ["probable person (person) · level 5",
    "expected people 1.23 (interval 0.50–2.00)", "128 px, 2.92 m² · mean p(person) 0.90", "from the prediction"]);
  const out = { ...person, expected: null, mean_p: null, map: "orthomosaic run",
    count_note: "outside the model's validated domain: not assessable here" };
  assert.deepEqual(objectLines(out).slice(1), ["outside the model's validated domain: not assessable here",
    "128 px, 2.92 m²", "from the orthomosaic run"]);
});
