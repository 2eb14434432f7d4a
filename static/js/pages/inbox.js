// The annotator's inbox page's entry (inbox.html).
import { bindDraftSubmit } from "../inbox_page.js";

bindDraftSubmit();
