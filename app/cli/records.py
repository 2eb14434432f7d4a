"""The server's records taken out or put back: ``backup``, ``restore``, ``export-labels`` and ``report`` (a
flight's signed evidence report)."""

from __future__ import annotations

import json
from pathlib import Path

from app.cli.common import DATA_DIR, CommandGroup, db_session, opt, print_error

commands = CommandGroup()


@commands.command(
    "report", "evidence report of a flight: report.html, report.pdf, report.json",
    opt("--flight", type=int, required=True, help="flight id"),
    opt("--out", required=True, help="directory to write the three files into"),
    opt("--media", type=int, nargs="*", help="only these media ids of the flight"),
    opt("--table", type=int, help="risk table version id (default: the default table)"),
    opt("--data-dir", help="where the database and files live (default $GROUNDRISK_DATA_DIR or ./data)"),
    opt("--model", help="ONNX model whose card goes into the report (default: the installed one)"),
)
def cmd_report(args) -> int:
    from app.reporting import write_report
    from app.services import reports
    from app.services.signing import Signer
    from app.storage import Storage

    with db_session(args, model=args.model) as (session, settings):
        report = reports.gather(session, Storage(settings.files_dir), args.flight, media_ids=args.media,
                                table_id=args.table, model_card=reports.installed_card(settings))
        report = Signer(settings.data_dir / "signing").sign(report)
        paths = write_report(report, Path(args.out))
        reports.record_issued_pdf(session, report, paths["pdf"].read_bytes(), actor="cli")
    print(json.dumps({k: str(v) for k, v in paths.items()}))
    return 0


@commands.command("backup", "database + files into one .tar.gz", opt("--out", required=True), DATA_DIR)
def cmd_backup(args) -> int:
    from app.config import Settings
    from app.services.backup import backup

    settings = Settings.from_env(data_dir=args.data_dir)
    manifest = backup(settings.database_url, settings.files_dir, Path(args.out))
    print(f"backed up the database and {manifest['files']} files ({manifest['bytes'] / 1e6:.1f} MB) to {args.out}")
    return 0


@commands.command(
    "restore", "put a backup in place (an empty data dir, or --force)",
    opt("file"),
    opt("--force", action="store_true", help="replace a non-empty data dir"),
    DATA_DIR,
)
def cmd_restore(args) -> int:
    from app.config import Settings
    from app.services.backup import restore

    settings = Settings.from_env(data_dir=args.data_dir)
    manifest = restore(Path(args.file), settings.database_url, settings.data_dir, settings.files_dir, args.force)
    print(f"restored {args.file} ({manifest.get('files', '?')} files, {manifest.get('models', 0)} model files, made "
          f"{manifest.get('created', '?')})")
    if manifest["missing"]:
        print_error(f"{len(manifest['missing'])} files the database names are missing: "
                    + "; ".join(manifest["missing"][:10]) + (" ..." if len(manifest["missing"]) > 10 else ""))
        return 1
    print("check: every file the database names is present")
    return 0


@commands.command(
    "export-labels", "accepted labels as a deterministic SDD-layout zip (+ COCO RLE JSON)",
    opt("--flight", type=int, help="one flight (default: all)"),
    opt("--out", required=True, help="zip file to write"),
    DATA_DIR,
)
def cmd_export_labels(args) -> int:
    from app.services import exports
    from app.storage import Storage

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    try:
        with db_session(args) as (session, settings), partial.open("wb") as f:
            manifest = exports.write_zip(f, session, Storage(settings.files_dir), args.flight)
        partial.replace(out)
    finally:
        partial.unlink(missing_ok=True)
    print(json.dumps({"out": str(out), "labels": manifest["count"], "bytes": out.stat().st_size}))
    return 0
