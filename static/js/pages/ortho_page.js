// The orthomosaic page's entry (ortho.html): the tiled map of the image and its layers. `window.groundrisk`
// holds the viewer for the tests and the browser console; no module reads it.
import { startOrthoViewer } from "../ortho_viewer.js";

const viewer = await startOrthoViewer(document.getElementById("ortho-page"), globalThis.L);
window.groundrisk = { ortho: viewer };
