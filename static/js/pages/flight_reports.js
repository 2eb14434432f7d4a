// The flight page's report links with their build progress (flight.html; the gallery is flight_page.js).
import { bindReportLinks } from "../report_progress.js";

bindReportLinks(document);
