// The flight map page's entry (flight_map.html, after the vendored Leaflet).
import { startFlightMap } from "../flight_map.js";

await startFlightMap();
