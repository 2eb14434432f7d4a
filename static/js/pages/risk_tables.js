// The risk tables page's entry (risk_tables.html).
import { startRiskTables } from "../risk_tables_page.js";

startRiskTables();
