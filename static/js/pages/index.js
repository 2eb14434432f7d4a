// The flights page's entry (index.html).
import { bindNewFlight } from "../index_page.js";

bindNewFlight();
