"""Accounts on the server's database: ``user`` (create, list, disable, enable) and ``token`` (create, list,
revoke)."""

from __future__ import annotations

import sys

from app.cli.common import DATA_DIR, CommandError, CommandGroup, db_session, opt

commands = CommandGroup()


def _read_password(prompt: str = "password: ") -> str:
    """From stdin when piped (one line), else an interactive prompt asked twice."""
    import getpass

    if not sys.stdin.isatty():
        return sys.stdin.readline().rstrip("\n")
    first = getpass.getpass(prompt)
    if getpass.getpass("again: ") != first:
        raise CommandError("the passwords differ")
    return first


def _user(session, name: str | None):
    from app.services import accounts

    user = accounts.get_user(session, name or "")
    if user is None:
        raise CommandError(f"no user {name!r} (create it with `groundrisk user create {name} --role ROLE`)")
    return user


@commands.command(
    "user", "accounts: user create NAME --role ROLE (password from stdin or prompt), user list, "
            "user disable|enable NAME (disable ends sessions, revokes tokens)",
    opt("action", choices=("create", "list", "disable", "enable")),
    opt("name", nargs="?"),
    opt("--role", choices=("admin", "analyst", "annotator", "regulator"), help="for create"),
    DATA_DIR,
)
def cmd_user(args) -> int:
    from app.services import accounts

    if args.action == "create":
        password = _read_password()
    with db_session(args) as (session, _):
        if args.action == "list":
            for u in accounts.list_users(session):
                print(f"{u.username}\t{u.role}\t{'disabled' if u.disabled else 'enabled'}")
            return 0
        if args.action == "create":
            if not args.name or not args.role:
                raise CommandError("user create NAME --role ROLE")
            user = accounts.create_user(session, username=args.name, role=args.role, password=password)
            print(f"created user {user.username} ({user.role})")
            return 0
        user = _user(session, args.name)
        accounts.set_disabled(session, user, args.action == "disable", actor="cli")
        print(f"{args.action}d user {user.username}" + (": its sessions ended, its tokens revoked"
                                                        if args.action == "disable" else ""))
    return 0


@commands.command(
    "token", "token create NAME [--days N]: print a new API token (Authorization: Bearer TOKEN); "
             "token list [NAME]; token revoke ID",
    opt("action", choices=("create", "list", "revoke")),
    opt("name", nargs="?", help="create/list: the user; revoke: the token id"),
    opt("--label", help="what the token is for"),
    opt("--days", type=int, default=90, help="lifetime in days (default 90, at most 365)"),
    DATA_DIR,
)
def cmd_token(args) -> int:
    from app.services import accounts

    with db_session(args) as (session, _):
        if args.action == "create":
            print(accounts.create_token(session, user=_user(session, args.name), name=args.label or "cli",
                                        days=args.days, actor="cli"))
        elif args.action == "list":
            user = _user(session, args.name) if args.name else None
            for t in accounts.list_tokens(session, user):
                p = accounts.public_token(t)
                state = "active" if p.active else ("revoked" if p.revoked_at else "expired")
                until = p.expires_at.isoformat(timespec="minutes") if p.expires_at else "never"
                print(f"{p.id}\t{p.username}\t{p.name}\t{state}\texpires {until}")
        else:
            if not (args.name or "").isdigit():
                raise CommandError("token revoke ID (the id from `groundrisk token list`)")
            row = accounts.revoke_token(session, int(args.name), by=None)
            print(f"revoked token {row.id} of {row.user.username}")
    return 0
