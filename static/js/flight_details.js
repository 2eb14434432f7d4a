// Flight page: the "Scale and aircraft" form (PATCH /api/flights/{id}); empty fields clear a value.
import { api } from "./api.js";

export const FLIGHT_NUMBER_FIELDS = ["altitude_m", "sensor_width_mm", "focal_length_mm",
  "ua_dimension_m", "ua_speed_ms", "ua_mass_kg"];

export function bindFlightForm(flightId) {
  const form = document.getElementById("flight-form");
  if (!form || form.inert) return;
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const data = new FormData(form);
    const body = {};
    for (const key of FLIGHT_NUMBER_FIELDS) body[key] = data.get(key) ? Number(data.get(key)) : null;
    try {
      await api(`/api/flights/${flightId}`, { method: "PATCH", json: body });
      location.reload(); // the summary and the critical area are drawn by the server
    } catch (err) {
      document.getElementById("flight-form-error").textContent = err.message;
    }
  });
}
