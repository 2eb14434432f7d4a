// Flights page: create a flight, then go to it (once: a double click or a second Enter while the first request
// is on its way makes no second flight).
import { api } from "./api.js";
import { FLIGHT_NUMBER_FIELDS } from "./flight_details.js";

/** The form that creates a flight (absent for roles that may not create one). */
export function bindNewFlight() {
  const form = document.getElementById("new-flight"); // absent for roles that may not create flights
  let creating = false;
  form?.addEventListener("submit", async (event) => {
    event.preventDefault();
    if (creating) return;
    creating = true;
    const submit = form.querySelector("[type=submit]");
    if (submit) submit.disabled = true;
    const data = new FormData(form);
    const body = { name: data.get("name"), camera: data.get("camera") || null, notes: data.get("notes") || "" };
    for (const key of FLIGHT_NUMBER_FIELDS) {
      if (data.get(key)) body[key] = Number(data.get(key));
    }
    try {
      const flight = await api("/api/flights", { method: "POST", json: body });
      location.href = `/flights/${flight.id}`;
    } catch (err) {
      document.getElementById("new-flight-error").textContent = err.message;
      creating = false;
      if (submit) submit.disabled = false;
    }
  });
}
