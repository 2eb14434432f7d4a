// The Models page's entry (models.html): the retrain card (admins), then the versions table.
import { startModelsPage } from "../models_page.js";
import { bindRetrainCard } from "../models_retrain.js";

if (document.getElementById("retrain-card")) bindRetrainCard();
startModelsPage();
