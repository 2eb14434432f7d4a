// The regulator page's entry (regulator.html).
import { bindVerifier } from "../regulator_page.js";

bindVerifier();
