"""Landing zones and evidence reports (issue 7): GET /api/media/{id}/landing-zones,
GET /api/flights/{id}/report.{html,pdf,json}, and the read-only regulator page /regulator."""

from __future__ import annotations

import hashlib
from typing import Annotated, Literal

from fastapi import APIRouter, Body, Depends, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response

from app.deps import CurrentUser, SessionDep, StateDep
from app.maps import ground, zones
from app.policy import AUDITORS
from app.reporting import render_html, render_pdf
from app.reporting.received import report_from_json, report_from_pdf
from app.risk.buffers import BufferName, buffers_by_name
from app.risk.decision import RuleName, rule_by_name
from app.services import labels, media, report_progress, reports, risk_tables, signing

router = APIRouter(tags=["landing zones and reports"])
Buffer = Annotated[float | None, Query(ge=0, le=100_000)]


@router.get("/api/media/{media_id}/landing-zones")
def landing_zones(media_id: int, session: SessionDep, state: StateDep,
                  max_level: Annotated[int, Query(ge=1, le=6, description="zones hold no level >= k")] = 2,
                  radius_px: Annotated[float | None, Query(ge=0, le=100_000)] = None,
                  radius_m: Annotated[float | None, Query(ge=0, le=10_000)] = None,
                  buffer_3: Buffer = None, buffer_4: Buffer = None, buffer_5: Buffer = None,
                  top_n: Annotated[int, Query(ge=0, le=50)] = 5, table: int | None = None,
                  rule: RuleName = "conservative", buffers: BufferName = "default",
                  source: Literal["record", "prediction"] = "record") -> dict:
    """Ranked landing zones of the latest prediction (from the stored mask, probabilities and confidence; no
    re-inference), searched on its risk map under the decision ``rule`` grown by the safety ``buffers``.

    Radius in metres (``radius_m``, needs the flight's altitude/camera or EXIF) or pixels (``radius_px``);
    ``buffer_L`` keeps a zone that far from level L and up, in the radius' unit. The ground scale used is
    in ``scale`` and in ``landing_zone_search``.
    """
    row = media.get(session, media_id)
    scale = ground.media_scale(row)
    params = zones.make_params(max_level, radius_px, radius_m, {3: buffer_3, 4: buffer_4, 5: buffer_5}, top_n,
                               scale)
    label = labels.record_label(session, media_id) if source == "record" else None
    return zones.media_zones(state.storage, row, risk_tables.resolve(session, table), params,
                             scale, rule_by_name(rule), buffers_by_name(buffers), label)


PROGRESS = report_progress.ReportProgress()
"""The report builds of this server process that asked to be tracked (``progress=TOKEN``)."""


def _report(session, state, user, flight_id: int, media_ids: list[int] | None, table: int | None, **options) -> dict:
    card = state.model.segmenter.card if state.model.segmenter is not None else None
    return reports.gather(session, state.storage, flight_id, media_ids=media_ids or None, table_id=table,
                          model_card=card, with_audit=user.role in AUDITORS, **options)


@router.get("/api/flights/{flight_id}/report.{fmt}", response_class=Response,
            responses={200: {"content": {"text/html": {}, "application/pdf": {}, "application/json": {}}}})
def flight_report(flight_id: int, fmt: Literal["html", "pdf", "json"], session: SessionDep, state: StateDep,
                  user: CurrentUser,
                  media_id: Annotated[list[int] | None, Query(alias="media")] = None,
                  table: int | None = None,
                  max_level: Annotated[int, Query(ge=1, le=6)] = 2,
                  radius_px: Annotated[float | None, Query(ge=0, le=100_000)] = None,
                  radius_m: Annotated[float | None, Query(ge=0, le=10_000)] = None,
                  rule: RuleName = "conservative",
                  progress: Annotated[str | None, Query(description="a token of the caller's choosing (8-64 of "
                                                        "A-Z a-z 0-9 - _): GET /api/report-progress/{token} says "
                                                        "how far the build has got")] = None) -> Response:
    """The flight's evidence report (``media=ID`` repeated: only those images) as HTML, PDF or JSON;
    landing zones with ``max_level``/``radius_m``/``radius_px`` (default 2.5 m with a scale, else 16 px);
    overlays and zones under the decision ``rule``; the audit trail for the roles allowed to read it."""
    step = PROGRESS.start(user.id, progress) if progress is not None else None
    try:
        report = _report(session, state, user, flight_id, media_id, table, zone_level=max_level,
                         radius_px=radius_px, radius_m=radius_m, rule=rule_by_name(rule), progress=step)
        n = report["selection"]["media_count"]
        name = f"groundrisk-flight-{flight_id}-report.{fmt}"
        report = state.signer.sign(report)
        if fmt == "json":
            return JSONResponse(report, headers={"Content-Disposition": f'inline; filename="{name}"'})
        if step:
            step(n, n, "signing and laying out the HTML")
        html = render_html(report)
        if fmt == "html":
            return HTMLResponse(html)
        if step:
            step(n, n, "rendering the PDF")
        pdf = render_pdf(html, report)
        reports.record_issued_pdf(session, report, pdf, actor=user.username)
        return Response(pdf, media_type="application/pdf",
                        headers={"Content-Disposition": f'attachment; filename="{name}"'})
    finally:
        if progress is not None:
            PROGRESS.finish(user.id, progress)


@router.get("/api/report-progress/{token}")
def report_progress_of(token: str, user: CurrentUser) -> dict:
    """How far the caller's report build under ``token`` (``progress=`` of the report request) has got:
    ``done`` of ``total`` media, the ``stage``, ``finished``, ``elapsed_s``; ``started`` false before it starts
    (or once this server process has forgotten it)."""
    return PROGRESS.get(user.id, token)


@router.get("/regulator", response_class=HTMLResponse, include_in_schema=False)
def regulator_page(request: Request, session: SessionDep, state: StateDep) -> HTMLResponse:
    """Read-only view: flights, their evidence (reports) and provenance (model, table, reviewers), the public
    key reports are signed with, and a check of a report file."""
    return request.app.state.templates.TemplateResponse(
        request, "regulator.html", {"flights": reports.provenance_overview(session), "signer": state.signer,
                                    "audit_chain": state.audit_chain})


@router.get("/regulator/flights/{flight_id}", response_class=HTMLResponse, include_in_schema=False)
def regulator_flight_page(flight_id: int, request: Request, session: SessionDep, state: StateDep,
                          user: CurrentUser) -> HTMLResponse:
    """One flight for a regulator: the SORA mitigation sections, the UA critical area, the model's validated
    limits, open corrections and reviews, and the signed report downloads (the report's own data)."""
    report = _report(session, state, user, flight_id, None, None, with_overlays=False)  # the page shows no images
    return request.app.state.templates.TemplateResponse(
        request, "regulator_flight.html", {"r": report, "open_work": reports.open_work(report)})


@router.get("/api/signing-key")
def signing_key(state: StateDep) -> dict:
    """The Ed25519 public key (base64, raw 32 bytes) this installation signs its reports with."""
    return {"algorithm": signing.ALGORITHM, "public_key": state.signer.public_key,
            "fingerprint": state.signer.fingerprint}


def _verdict(session, state, report: dict) -> dict:
    problem = signing.check_signature(report, state.signer.public_key)
    mismatches, checked = reports.verify_hashes(session, state.storage, report)
    return {"signature_valid": problem is None, "signature_problem": problem, "hashes_checked": checked,
            "hash_mismatches": mismatches, "valid": problem is None and not mismatches,
            "signed_sha256": report["signature"].get("signed_sha256") if problem is None else None}


async def _raw_body(request: Request) -> bytes:
    """The request body as sent (read within the route's limit by ``app.security``), parsed by the route."""
    return await request.body()


@router.post("/api/reports/verify", openapi_extra={"requestBody": {"required": True, "description": "a report.json "
             "as downloaded", "content": {"application/json": {"schema": {"type": "object"}}}}})
def verify_report(body: Annotated[bytes, Depends(_raw_body)], session: SessionDep, state: StateDep) -> dict:
    """Check a downloaded report: its signature (unchanged since it was made, made by this installation), then
    every sha256 it names against the database (inputs, output maps, models, risk table, decision rule) and an
    orthomosaic's COGs against the store's files, hashed again. The
    JSON is bounded before it is parsed (``app.reporting.received``: 413 past the largest report this server
    issues, 422 for duplicate keys). ``signed_sha256`` is given only for a valid signature."""
    return _verdict(session, state, report_from_json(body))


@router.post("/api/reports/verify-pdf")
def verify_report_pdf(pdf: Annotated[bytes, Body(media_type="application/pdf", description="a report PDF as "
                                                 "downloaded, the raw file")], session: SessionDep,
                      state: StateDep) -> dict:
    """Check a downloaded report PDF (the raw file as the body): the signed report JSON it embeds (signature and
    hashes, as ``/api/reports/verify``), and whether this exact file was issued here (its sha256 in the audit
    trail: any changed byte of the PDF, its pages included, makes it unknown)."""
    report = report_from_pdf(pdf)
    out = _verdict(session, state, report)
    issued = reports.issued_pdf(session, hashlib.sha256(pdf).hexdigest())
    matches = issued is not None and issued["signed_sha256"] == out["signed_sha256"]
    return {**out, "pdf_sha256": hashlib.sha256(pdf).hexdigest(), "issued": issued,
            "valid": out["valid"] and matches, "flight": report.get("flight", {}).get("id")}
