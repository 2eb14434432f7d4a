// Flights page: create a flight, then go to it.
import { api } from "./api.js";
import { FLIGHT_NUMBER_FIELDS } from "./flight_details.js";

const form = document.getElementById("new-flight"); // absent for roles that may not create flights
form?.addEventListener("submit", async (event) => {
  event.preventDefault();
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
  }
});
