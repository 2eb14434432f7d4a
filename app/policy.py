"""Who may call what: ONE table, checked for every request by ``app.security.SecurityMiddleware``.

HOW TO ADD A ROUTE (other features): add one line per (METHOD, path template) to POLICY below, with the
path written exactly as FastAPI declares it (router prefix + route path, e.g. "/api/media/{media_id}"),
mapping to the roles allowed. A route that is in neither POLICY nor PUBLIC is refused with a 403 naming
the missing entry (fail closed), and tests/web/test_auth_matrix.py fails until it is listed.

Roles: admin (users, models, settings, and everything an analyst does), analyst (flights, uploads,
inference, risk tables, review), annotator (edit and submit labels), regulator (read-only, reports,
audit). Without a login a protected route answers 401; with the wrong role 403.
"""

from __future__ import annotations

from app.vocabulary import Role

ROLES = tuple(Role)  # admin, analyst, annotator, regulator (app.vocabulary)

EVERYONE = ROLES  # any logged-in user (read-only views)
ANALYSTS = ("admin", "analyst")  # flights, uploads, inference, risk tables, review
LABELLERS = ("admin", "analyst", "annotator")  # edit and submit labels
AUDITORS = ("admin", "regulator")  # audit trail, reports
ADMINS = ("admin",)  # users, tokens of others, models, settings

PUBLIC: set[tuple[str, str]] = {
    ("GET", "/healthz"),
    ("GET", "/login"),
    ("POST", "/login"),
    ("GET", "/setup"),  # first run only: 404 once an account exists (app/services/first_run.py)
    ("POST", "/setup"),  # guarded by the one-time code printed in the server's log
    ("GET", "/docs"),
    ("GET", "/docs/assets"),  # the Swagger UI files (app/routes/docs.py)
    ("GET", "/openapi.json"),
    ("GET", "/static"),  # the StaticFiles mount (every file under /static)
}
"""Reachable without a login (method, path template); HEAD is treated as GET everywhere."""

POLICY: dict[tuple[str, str], tuple[str, ...]] = {
    # --- session / accounts (issue 5)
    ("POST", "/logout"): EVERYONE,
    ("GET", "/api/me"): EVERYONE,
    ("POST", "/api/tokens"): EVERYONE,  # a token for oneself
    ("GET", "/api/tokens"): EVERYONE,  # one's own tokens (admins: ?everyone=true)
    ("DELETE", "/api/tokens/{token_id}"): EVERYONE,  # one's own (admins: any); others' are 404
    ("POST", "/api/users/{user_id}/disable"): ADMINS,
    ("POST", "/api/users/{user_id}/enable"): ADMINS,
    ("GET", "/api/users"): ADMINS,
    ("POST", "/api/users"): ADMINS,
    # --- audit (issue 5)
    ("GET", "/api/audit"): AUDITORS,
    ("GET", "/audit"): AUDITORS,
    ("GET", "/api/audit/chain"): ("admin", "analyst", "regulator"),  # the regulator page's re-check (issue 38)
    # --- flights and uploads
    ("GET", "/api/flights"): EVERYONE,
    ("POST", "/api/flights"): ANALYSTS,
    ("GET", "/api/flights/{flight_id}"): EVERYONE,
    ("PATCH", "/api/flights/{flight_id}"): ANALYSTS,
    ("DELETE", "/api/flights/{flight_id}"): ANALYSTS,
    ("GET", "/api/flights/{flight_id}/media"): EVERYONE,
    ("POST", "/api/flights/{flight_id}/media"): ANALYSTS,
    ("POST", "/api/flights/{flight_id}/process"): ANALYSTS,  # re-process with the active model (issue 38)
    ("GET", "/api/flights/{flight_id}/export.geojson"): EVERYONE,  # footprints and zones (issue 37)
    ("GET", "/api/flights/{flight_id}/export.kml"): EVERYONE,
    ("GET", "/api/flights/{flight_id}/export.tif"): EVERYONE,  # the risk mosaic of the footprints
    ("PUT", "/api/flights/{flight_id}/volume"): ANALYSTS,  # the operational volume (issue 37)
    ("DELETE", "/api/flights/{flight_id}/volume"): ANALYSTS,
    # --- media and layers
    ("GET", "/api/media/{media_id}"): EVERYONE,
    ("DELETE", "/api/media/{media_id}"): ANALYSTS,
    ("GET", "/api/media/{media_id}/image"): EVERYONE,
    ("GET", "/api/media/{media_id}/layers/{layer}.png"): EVERYONE,
    ("GET", "/api/media/{media_id}/data/{kind}.png"): EVERYONE,
    ("GET", "/api/media/{media_id}/tiles/{layer}/{z}/{x}/{y}.png"): EVERYONE,  # an orthomosaic's tiles (issue 37)
    ("GET", "/api/media/{media_id}/maptiles/{layer}/{z}/{x}/{y}.png"): EVERYONE,  # in place on a web map
    ("GET", "/api/media/{media_id}/maptiles/{layer}.json"): EVERYONE,  # their TileJSON
    # --- jobs
    ("GET", "/api/jobs/{job_id}"): EVERYONE,
    ("POST", "/api/jobs/{job_id}/retry"): ANALYSTS,
    # --- risk tables
    ("GET", "/api/risk-tables"): EVERYONE,
    ("POST", "/api/risk-tables"): ANALYSTS,
    ("GET", "/api/risk-tables/{table_id}"): EVERYONE,
    ("GET", "/api/risk-tables/{table_id}/export"): EVERYONE,
    ("POST", "/api/risk-tables/{table_id}/default"): ANALYSTS,
    # --- pages
    ("GET", "/"): EVERYONE,
    ("GET", "/flights/{flight_id}"): EVERYONE,
    ("GET", "/flights/{flight_id}/map"): EVERYONE,  # the flight map (issue 37)
    ("GET", "/media/{media_id}"): EVERYONE,
    ("GET", "/risk-tables"): EVERYONE,
    ("GET", "/account"): EVERYONE,  # one's tokens (admins: users and everyone's tokens)
    ("GET", "/models"): EVERYONE,  # model versions side by side; activating is the admins' (issue 38)
    # --- annotation / labels (issue 6): add lines here
    ("POST", "/api/media/{media_id}/labels"): LABELLERS,
    ("GET", "/api/media/{media_id}/labels"): EVERYONE,
    ("GET", "/api/labels/{label_id}.png"): EVERYONE,
    ("POST", "/api/labels/{label_id}/submit"): LABELLERS,
    ("POST", "/api/labels/submit"): LABELLERS,  # several drafts in one batch (issue 38)
    ("GET", "/api/inbox"): LABELLERS,  # what awaits the caller: rejected labels, drafts, the uncertainty queue
    ("GET", "/inbox"): LABELLERS,  # its page (issue 38)
    ("PUT", "/api/media/{media_id}/assignee"): ANALYSTS,  # who labels an image or frame (the inbox, issue 38)
    ("POST", "/api/labels/{label_id}/review"): ANALYSTS,
    ("GET", "/api/labels/{label_id}/diff.png"): EVERYONE,  # the reviewer's compare layer (issue 18)
    ("GET", "/api/review-inbox"): ANALYSTS,  # submitted labels awaiting review (issue 18)
    ("GET", "/review"): ANALYSTS,  # the review inbox page (issue 18)
    ("GET", "/api/media/{media_id}/superpixels.png"): EVERYONE,
    ("POST", "/api/media/{media_id}/assist/grabcut"): LABELLERS,  # the editor's GrabCut box (issue 17)
    ("GET", "/api/exports/labels.zip"): LABELLERS,  # the training data: images + labels of every flight
    ("GET", "/api/models"): EVERYONE,
    ("POST", "/api/models/{version_id}/activate"): ADMINS,
    ("POST", "/api/models/retrain"): ADMINS,
    ("GET", "/api/models/retrain"): EVERYONE,
    # --- landing zones + reports (issue 7): add lines here
    ("GET", "/api/media/{media_id}/landing-zones"): EVERYONE,  # drawn in the viewer
    ("GET", "/api/flights/{flight_id}/report.{fmt}"): ("admin", "analyst", "regulator"),
    ("GET", "/api/report-progress/{token}"): ("admin", "analyst", "regulator"),  # one's own builds (issue 38)
    ("GET", "/regulator"): ("admin", "analyst", "regulator"),
    ("GET", "/regulator/flights/{flight_id}"): ("admin", "analyst", "regulator"),
    ("GET", "/api/signing-key"): EVERYONE,
    ("POST", "/api/reports/verify"): ("admin", "analyst", "regulator"),  # a read: checks, changes nothing
    ("POST", "/api/reports/verify-pdf"): ("admin", "analyst", "regulator"),
    # --- video (issue 8)
    ("POST", "/api/media/{media_id}/process"): ANALYSTS,
    ("POST", "/api/jobs/{job_id}/cancel"): ANALYSTS,
    ("GET", "/api/media/{media_id}/frames"): EVERYONE,
    ("GET", "/api/media/{media_id}/timeline.json"): EVERYONE,
    ("GET", "/api/media/{media_id}/annotated.mp4"): EVERYONE,
    ("GET", "/api/media/{media_id}/shares.csv"): EVERYONE,
    ("GET", "/api/media/{media_id}/shares.json"): EVERYONE,
    ("POST", "/api/media/{media_id}/propagate"): LABELLERS,  # a frame's correction carried to its neighbours
}

RATE_LIMITED: set[tuple[str, str]] = {
    ("POST", "/api/flights/{flight_id}/media"),
    ("POST", "/api/jobs/{job_id}/retry"),
    ("POST", "/api/media/{media_id}/process"),
    ("POST", "/api/flights/{flight_id}/process"),
}
"""Routes that start inference: each user draws from a token bucket (settings inference_rate_per_minute)."""


def allowed_roles(method: str, path: str) -> tuple[str, ...] | None:
    """Roles allowed on (method, template); None when the policy has no entry (deny)."""
    return POLICY.get(("GET" if method == "HEAD" else method, path))


def is_public(method: str, path: str) -> bool:
    return ("GET" if method == "HEAD" else method, path) in PUBLIC
