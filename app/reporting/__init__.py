"""Rendering of evidence reports (:func:`app.services.reports.gather` dicts): HTML from
``templates/report.html``, PDF from that same HTML with WeasyPrint, and the three files on disk.

The HTML is self-contained (inline CSS, overlays and plots as data: URIs), so it opens offline and prints as
is. Numbers and field names are formatted here (Jinja filters :func:`fmt`, ``pct``, ``num``, ``label``), never
in the report dict: the JSON keeps the raw values.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jinja2

from app.reporting.received import EMBEDDED_NAME
from app.services.errors import ServiceError

TEMPLATES = Path(__file__).resolve().parent.parent.parent / "templates"


class PdfUnavailable(ServiceError):
    status_code = 503


_env: jinja2.Environment | None = None

LABELS = {
    "epochs": "epochs", "iterations": "iterations", "minutes": "minutes", "epoch": "epoch", "iter": "iteration",
    "loss": "loss", "class_miou": "class mIoU", "risk_miou": "risk mIoU", "acc": "pixel accuracy",
    "arch": "architecture", "input_w": "input width", "input_h": "input height", "crop": "crop", "batch": "batch",
    "lr": "learning rate", "weight_decay": "weight decay", "bf16": "bfloat16", "train": "train", "val": "val",
    "max_abs_logit_diff": "max |logit difference|", "argmax_agreement": "argmax agreement", "images": "images",
    "people": "people", "cars": "cars", "bicycles": "bicycles", "person": "person", "car": "car",
    "bicycle": "bicycle", "accepted": "accepted", "submitted": "submitted", "rejected": "rejected",
    "draft": "draft", "image": "image", "video": "video", "frame": "video frame",
}
"""Human labels of the field names the report shows (others: underscores become spaces)."""


def label(key: object) -> str:
    """The human label of a report field name."""
    return LABELS.get(str(key), str(key).replace("_", " "))


def fmt(value: object, digits: int = 3) -> str:
    """A report value for reading: None ``n/a``, booleans yes/no, floats with ``digits`` decimals (tiny or huge
    ones in 3 significant digits), dicts as ``label value`` pairs, lists joined."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if value != 0 and (abs(value) < 10 ** -digits or abs(value) >= 1e6):
            return f"{value:.3g}"
        return f"{value:.{digits}f}".rstrip("0").rstrip(".") if "." in f"{value:.{digits}f}" else f"{value}"
    if isinstance(value, dict):
        return " · ".join(f"{label(k)} {fmt(v, digits)}" for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return ", ".join(fmt(v, digits) for v in value)
    return str(value)


FILTERS = {
    "pct": lambda x, d=1: "" if x is None else f"{100 * x:.{d}f}%",
    "num": lambda x, d=3: "n/a" if x is None else f"{x:.{d}f}",
    "fmt": fmt,
    "label": label,
    "area": lambda m2: "n/a" if m2 is None else f"{m2:,.0f} m²".replace(",", " "),
    "sec": lambda s: "n/a" if s is None else f"{s:.2f} s",
    "when": lambda iso: "" if not iso else str(iso).replace("T", " ").removesuffix("+00:00"),
    "count": lambda n: "n/a" if n is None else str(n),
}
"""The Jinja filters of the report's templates; the web app installs them too, for the pages that include the
report's sections (the regulator's flight page)."""


def install_filters(env: jinja2.Environment) -> jinja2.Environment:
    env.filters.update(FILTERS)
    return env


def _environment() -> jinja2.Environment:
    global _env
    if _env is None:
        _env = install_filters(jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True))
    return _env


def render_html(report: dict) -> str:
    """The report as one HTML page (the same template the PDF is made from)."""
    return _environment().get_template("report.html").render(r=report)


def render_pdf(html: str, report: dict | None = None) -> bytes:
    """PDF bytes of the report HTML (WeasyPrint), carrying ``report`` (the signed dict) as the embedded file
    ``report.json`` so the PDF alone can be checked; PdfUnavailable (503) when WeasyPrint is not installed."""
    try:
        from weasyprint import HTML, Attachment
    except (ImportError, OSError) as exc:  # OSError: pango missing
        raise PdfUnavailable(f"PDF rendering needs WeasyPrint and pango: {exc}") from exc
    attachments = [] if report is None else [Attachment(
        string=json.dumps(report, indent=1), name=EMBEDDED_NAME, description="the signed report this PDF shows")]
    return HTML(string=html, base_url=str(TEMPLATES)).write_pdf(attachments=attachments)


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
    _write(paths["pdf"], render_pdf(html, report))
    return paths
