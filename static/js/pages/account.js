// The account page's entry (account.html).
import { startAccountPage } from "../account_page.js";

startAccountPage();
