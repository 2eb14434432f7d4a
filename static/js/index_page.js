// Flights page: create a flight, then go to it.
import { api } from "./api.js";

const form = document.getElementById("new-flight");
form.addEventListener("submit", async (event) => {
  event.preventDefault();
  const data = new FormData(form);
  const body = { name: data.get("name"), camera: data.get("camera") || null, notes: data.get("notes") || "" };
  if (data.get("altitude_m")) body.altitude_m = Number(data.get("altitude_m"));
  try {
    const flight = await api("/api/flights", { method: "POST", json: body });
    location.href = `/flights/${flight.id}`;
  } catch (err) {
    document.getElementById("new-flight-error").textContent = err.message;
  }
});
