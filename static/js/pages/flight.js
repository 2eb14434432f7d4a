// The flight page's entry (flight.html): the gallery with its uploads and bulk actions, then the report links
// with their build progress.
import { startFlightPage } from "../flight_page.js";
import { bindReportLinks } from "../report_progress.js";

startFlightPage();
bindReportLinks(document);
