// A video's timeline page's entry (timeline.html).
import { startTimeline } from "../timeline_page.js";

await startTimeline();
