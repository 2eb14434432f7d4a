// The image viewer page's entry (viewer.html): builds the viewer, the mask editor on it, the landing zones and
// the model versions card, then starts the viewer. `window.groundrisk` holds the viewer's and the editor's
// interfaces for the tests and the browser console; no module reads it.
import { api } from "../api.js";
import { createEditor } from "../editor/editor.js";
import { bindModelsPanel } from "../editor/models_panel.js";
import { createViewer } from "../viewer.js";
import { bindZones } from "../zones.js";

const root = document.getElementById("viewer-app");
const viewer = createViewer(root, api);
const editor = createEditor(viewer, root, api);
viewer.attachEditor(editor);
bindZones(root);
bindModelsPanel();
window.groundrisk = { viewer, editor };
await viewer.start();
