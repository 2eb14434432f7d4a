"""Running and keeping the server: ``serve``, ``worker``, ``audit verify``, ``db upgrade``."""

from __future__ import annotations

import argparse

from app.cli.common import DATA_DIR, CommandGroup, db_session, opt, print_error
from app.config import SETTINGS_HELP

commands = CommandGroup()


@commands.command(
    "serve", "run the web app",
    opt("--host", default="127.0.0.1"),
    opt("--port", type=int, default=8000),
    opt("--data-dir", help="where the database and files live (default $GROUNDRISK_DATA_DIR or ./data)"),
    formatter_class=argparse.RawDescriptionHelpFormatter,
    epilog="settings (environment variables; flags win):\n" + "\n".join(f"  {line}" for line in SETTINGS_HELP.values()),
)
def cmd_serve(args) -> int:
    from app.config import Settings
    from app.main import run_server

    run_server(Settings.from_env(host=args.host, port=args.port, data_dir=args.data_dir))
    return 0


@commands.command(
    "worker", "run background jobs for servers with GROUNDRISK_QUEUE=celery (a Celery worker)",
    opt("--concurrency", type=int, help="jobs at once (default $GROUNDRISK_WORKER_CONCURRENCY or 1)"),
    opt("--data-dir", help="the server's data dir, shared (default $GROUNDRISK_DATA_DIR or ./data)"),
)
def cmd_worker(args) -> int:
    from app.config import Settings
    from app.jobs.celery_tasks import run_worker

    run_worker(Settings.from_env(data_dir=args.data_dir, worker_concurrency=args.concurrency))
    return 0


@commands.command("audit", "audit verify: check the audit trail's hash chain (exit 1 when broken)",
                  opt("action", choices=("verify",)), DATA_DIR)
def cmd_audit(args) -> int:
    from app.services import audit

    with db_session(args) as (session, _):
        result = audit.verify_chain(session)
    if not result["ok"]:
        print_error(f"audit trail broken at event {result['broken_at']}: {result['reason']}")
        return 1
    print(f"audit trail intact: {result['chained']} chained events verified"
          + (f" ({result['legacy']} older events from before the chain)" if result["legacy"] else ""))
    return 0


@commands.command("db", "database maintenance", opt("action", choices=("upgrade",)), DATA_DIR)
def cmd_db(args) -> int:
    from app.config import Settings
    from app.db import upgrade

    settings = Settings.from_env(data_dir=args.data_dir)
    upgrade(settings.database_url, files_dir=settings.files_dir)
    print(f"database at {settings.database_url} is up to date")
    return 0
