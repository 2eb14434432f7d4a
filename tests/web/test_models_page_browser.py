"""The Models page in Chromium (issue 38): versions side by side with their card's validation figures; an admin's
Activate asks first, listing what changes from the active version (a dismissed dialog changes nothing), and the
header's model badge follows; others see no Activate. Real SQLite file, real tiny ONNX models.

Skipped when playwright or /usr/bin/chromium is missing, unless CI is set (then they must run)."""

from __future__ import annotations

import json

import httpx

from app.db import make_engine, make_session_factory
from app.ml.model_card import card_path_for, load_card
from app.services import model_versions
from tests.conftest import make_tiny_model
from tests.web.conftest import bearer
from tests.web.test_browser import browser, log_in  # noqa: F401  (the module-scoped fixture)

FIGURES = {"classes": {"miou": 0.512}, "risk": {"miou": 0.705}, "person_iou": 0.301, "high_risk_called_safe": 0.05,
           "people_called_safe": 0.08, "images": 40, "images_per_s": 5.5, "cpu": {"model": "AMD EPYC",
                                                                                  "int8_path": "avx512-vnni"}}


def register_with_figures(settings) -> int:
    """A second tiny model whose card carries validation figures, registered (not active); its version id."""
    folder = settings.data_dir / "models" / "figures"
    folder.mkdir(parents=True)
    path = make_tiny_model(folder / "figures.onnx", seed=3)
    card = card_path_for(path)
    card.write_text(json.dumps(json.loads(card.read_text()) | {"metrics": FIGURES}))
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            return model_versions.register(session, load_card(path), path, source="retrain").id
    finally:
        engine.dispose()


def _models_page(browser, live_server, role: str):  # noqa: F811
    """(context, page) of ``role`` logged in, on the Models page once it has drawn the versions."""
    context = browser.new_context(viewport={"width": 1280, "height": 720}, base_url=live_server.url)
    page = context.new_page()
    log_in(page, role)
    page.click("#nav-models")
    page.wait_for_selector("#models-app[data-ready=true]")
    return context, page


def test_models_side_by_side_and_activation_asks_first(browser, live_server, settings):  # noqa: F811
    new = register_with_figures(settings)
    context, page = _models_page(browser, live_server, "admin")
    assert page.locator("#models-table thead th[data-model-id]").count() == 2
    column = page.locator(f"#models-table thead th[data-model-id='{new}']")
    figures = page.locator("#models-table tr[data-figure=class_miou] td").all_inner_texts()
    assert "0.512" in figures and "–" in figures  # the tiny test model's card has no figures

    asked: list[str] = []
    page.once("dialog", lambda d: (asked.append(d.message), d.dismiss()))
    column.locator("button.activate").click()
    page.wait_for_function("() => document.getElementById('models-msg').textContent.includes('not activated')")
    assert "instead of tiny-test 0" in asked[0] and "New predictions will use it" in asked[0]
    with httpx.Client(base_url=live_server.url, headers=bearer("admin")) as c:
        assert [v["id"] for v in c.get("/api/models").json() if v["is_active"]] != [new]
        page.once("dialog", lambda d: d.accept())
        column.locator("button.activate").click()
        page.wait_for_selector(f"#models-table thead th[data-model-id='{new}'] .badge")
        assert [v["id"] for v in c.get("/api/models").json() if v["is_active"]] == [new]
        sha = next(v["sha256"] for v in c.get("/api/models").json() if v["id"] == new)
    assert sha[:12] in page.inner_text("#model-status")

    other, analyst = _models_page(browser, live_server, "analyst")
    assert analyst.locator("button.activate").count() == 0
    other.close()
    context.close()


def test_the_retrain_card_names_the_labels_and_asks_first(browser, live_server):  # noqa: F811
    context, page = _models_page(browser, live_server, "admin")
    page.wait_for_function("() => document.getElementById('retrain-labels').textContent.includes('accepted')")
    assert "0 accepted label(s) to train on; at least 3 give" in page.inner_text("#retrain-labels")
    asked: list[str] = []
    page.once("dialog", lambda d: (asked.append(d.message), d.dismiss()))
    page.fill("#retrain-minutes", "12")
    page.click("#retrain-start")
    page.wait_for_function("() => document.getElementById('retrain-state').textContent === 'not started'")
    assert "for up to 12 min" in asked[0] and "Only 0 accepted label(s)" in asked[0]
    with httpx.Client(base_url=live_server.url, headers=bearer("admin")) as c:
        state = c.get("/api/models/retrain").json()
    assert state["state"] == "idle" and state["accepted_labels"] == 0 and state["min_labels"] == 3
    context.close()
