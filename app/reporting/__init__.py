"""Rendering of evidence reports (:func:`app.services.reports.gather` dicts): HTML from
``templates/report.html``, PDF from that same HTML with WeasyPrint, and the three files on disk.

The HTML is self-contained (inline CSS, overlays as data: URIs), so it opens offline and prints as is.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jinja2

from app.services.errors import ServiceError

TEMPLATES = Path(__file__).resolve().parent.parent.parent / "templates"


class PdfUnavailable(ServiceError):
    status_code = 503


_env: jinja2.Environment | None = None


def _environment() -> jinja2.Environment:
    global _env
    if _env is None:
        _env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True)
        _env.filters["pct"] = lambda x, d=1: "" if x is None else f"{100 * x:.{d}f}%"
        _env.filters["num"] = lambda x, d=3: "n/a" if x is None else f"{x:.{d}f}"
    return _env


def render_html(report: dict) -> str:
    """The report as one HTML page (the same template the PDF is made from)."""
    return _environment().get_template("report.html").render(r=report)


def render_pdf(html: str) -> bytes:
    """PDF bytes of the report HTML (WeasyPrint); PdfUnavailable (503) when WeasyPrint is not installed."""
    try:
        from weasyprint import HTML
    except (ImportError, OSError) as exc:  # OSError: pango missing
        raise PdfUnavailable(f"PDF rendering needs WeasyPrint and pango: {exc}") from exc
    return HTML(string=html, base_url=str(TEMPLATES)).write_pdf()


def _write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_report(report: dict, out_dir: Path) -> dict[str, Path]:
    """Write report.html, report.pdf and report.json into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    html = render_html(report)
    paths = {"html": out_dir / "report.html", "pdf": out_dir / "report.pdf", "json": out_dir / "report.json"}
    _write(paths["json"], (json.dumps(report, indent=1) + "\n").encode())
    _write(paths["html"], html.encode())
    _write(paths["pdf"], render_pdf(html))
    return paths
