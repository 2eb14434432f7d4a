import assert from "node:assert/strict";
import { test } from "node:test";

import { levelColour, volumeText } from "../../../static/js/flight_map.js";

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
