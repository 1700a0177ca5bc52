"""Command line: ``changecal serve``, ``changecal migrate``, ``changecal tokens …``."""

from __future__ import annotations

import argparse
import sys

from changecal.config import get_settings


def _service():  # noqa: ANN202
    from changecal.db import Database
    from changecal.events import Notifier
    from changecal.migrate import upgrade
    from changecal.service import CalibrationService

    settings = get_settings()
    upgrade(settings.database_url)
    db = Database.connect(settings.database_url, busy_timeout_ms=settings.sqlite_busy_timeout_ms)
    return CalibrationService(db, settings, Notifier())


def cmd_serve(args: argparse.Namespace) -> int:
    import os

    import uvicorn

    if args.host:
        os.environ["CHANGECAL_HOST"] = args.host
    if args.port:
        os.environ["CHANGECAL_PORT"] = str(args.port)
    get_settings.cache_clear()
    settings = get_settings()
    from changecal.main import TokensMissing, check_startup

    try:
        check_startup(settings, _service())
    except TokensMissing as exc:
        print(f"changecal: {exc}", file=sys.stderr)
        return 2
    from changecal.serve import uvicorn_options

    uvicorn.run("changecal.main:create_app", factory=True, host=settings.host, port=settings.port,
                workers=1, log_level=args.log_level, **uvicorn_options(settings))
    return 0


def cmd_migrate(_args: argparse.Namespace) -> int:
    from changecal.migrate import upgrade

    url = get_settings().database_url
    upgrade(url)
    print(f"database at the newest schema: {url}")
    return 0


def cmd_tokens(args: argparse.Namespace) -> int:
    from changecal.errors import ChangeCalError
    from changecal.schemas import Role, TokenCreate

    svc = _service()
    try:
        if args.action == "create":
            tok = svc.create_token(TokenCreate(name=args.name, role=Role(args.role)), actor="cli")
            print(f"token {tok.id} ({tok.role.value}, '{tok.name}'): {tok.token}")
            print("Keep it now: only its hash is stored.", file=sys.stderr)
        elif args.action == "list":
            for t in svc.list_tokens():
                state = f"revoked {t.revoked_at:%Y-%m-%d %H:%M}" if t.revoked_at else "active"
                print(f"{t.id:>4}  {t.role.value:<10} {state:<24} {t.name}")
        else:
            t = svc.revoke_token(args.id, actor="cli")
            print(f"token {t.id} ('{t.name}') revoked")
    except ChangeCalError as exc:
        print(f"changecal: {exc.message}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="changecal", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    serve = sub.add_parser("serve", help="run the service (DATABASE_URL, CHANGECAL_HOST, …)")
    serve.add_argument("--host")
    serve.add_argument("--port", type=int)
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(func=cmd_serve)
    sub.add_parser("migrate", help="bring the database to the newest schema").set_defaults(
        func=cmd_migrate)
    tokens = sub.add_parser("tokens", help="API tokens")
    tsub = tokens.add_subparsers(dest="action", required=True)
    create = tsub.add_parser("create")
    create.add_argument("--name", required=True)
    create.add_argument("--role", required=True, choices=["viewer", "controller", "operator",
                                                            "admin"])
    tsub.add_parser("list")
    revoke = tsub.add_parser("revoke")
    revoke.add_argument("id", type=int)
    tokens.set_defaults(func=cmd_tokens)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
