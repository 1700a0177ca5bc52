"""Command line: ``changecal serve``, ``changecal migrate``, ``changecal tokens …``,
``changecal export`` and ``changecal apply`` (mappings as a file)."""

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


APPLY_EXIT_CODES = """exit codes:
  0  applied, or nothing to change (the service already is as the file says)
  1  the file is invalid: it cannot be read, is not YAML, or a setting is wrong (every
     problem is listed with its path in the file, e.g. mappings[2].noise_band); nothing applied
  2  a difference was shown and not applied (--dry-run, declined, or no --yes and no terminal)
  3  the service refused a change (a name that looks like another mapping's, a signal the
     reference has no readings for, the mappings changed meanwhile); nothing was applied
  4  the service could not be reached, or refused the token (CHANGECAL_TOKEN)
 64  usage error (an unknown option)"""
EXPORT_EXIT_CODES = """exit codes:
  0  written to standard output
  1  an unknown --mapping or --cell value
  4  the service could not be reached, or refused the token (CHANGECAL_TOKEN)
 64  usage error"""
SERVICE_HELP = ("the running service (default $CHANGECAL_URL, else http://127.0.0.1:8000); "
                "a token, where it requires one, from $CHANGECAL_TOKEN")


def _client(args: argparse.Namespace):  # noqa: ANN202
    import os

    from changecal.sdk import ChangeCal

    return ChangeCal(args.url or os.environ.get("CHANGECAL_URL") or "http://127.0.0.1:8000",
                     token=os.environ.get("CHANGECAL_TOKEN") or None, timeout=30.0)


def _problems(exc) -> None:  # noqa: ANN001
    """The service's refusal: its sentence, or every problem on a line of its own."""
    if len(exc.errors) > 1:
        print(f"changecal: {len(exc.errors)} problems, nothing was applied:", file=sys.stderr)
        for e in exc.errors:
            print(f"  {e.field}: {e.message}", file=sys.stderr)
    else:
        print(f"changecal: {exc.detail}", file=sys.stderr)


def _service_exit(exc) -> int:  # noqa: ANN001
    """The exit code for an SDK error: 1 invalid, 3 refused, 4 unreachable or not allowed."""
    from changecal.sdk import ConflictError, ValidationError

    _problems(exc)
    if isinstance(exc, ValidationError):
        return 1
    if isinstance(exc, ConflictError):
        return 3
    return 4


def cmd_export(args: argparse.Namespace) -> int:
    from changecal.sdk import ChangeCalError

    try:
        with _client(args) as cc:
            text = cc.export_mappings(cell=args.cell, names=args.mapping or ())
    except ChangeCalError as exc:
        return _service_exit(exc)
    sys.stdout.write(text)
    return 0


def cmd_apply(args: argparse.Namespace) -> int:
    from changecal.cellfile import MappingFileResult, describe
    from changecal.sdk import ChangeCalError

    try:
        text = sys.stdin.read() if args.file == "-" else open(args.file, encoding="utf-8").read()
    except (OSError, UnicodeDecodeError) as exc:
        print(f"changecal: cannot read {args.file}: {exc}", file=sys.stderr)
        return 1
    try:
        with _client(args) as cc:
            shown = MappingFileResult.model_validate(
                cc.apply_mappings(text, dry_run=True, prune=args.prune))
            print(describe(shown))
            if not any(s.action != "unchanged" for s in shown.steps):
                return 0
            if args.dry_run:
                print("not applied (--dry-run)", file=sys.stderr)
                return 2
            if not args.yes:
                if not sys.stdin.isatty() or args.file == "-":
                    print("not applied: run with --yes to apply without asking", file=sys.stderr)
                    return 2
                answer = input("Apply these changes? [y/N] ").strip().lower()
                if answer not in ("y", "yes"):
                    print("not applied", file=sys.stderr)
                    return 2
            done = MappingFileResult.model_validate(
                cc.apply_mappings(text, dry_run=False, prune=args.prune, plan=shown.plan))
    except ChangeCalError as exc:
        return _service_exit(exc)
    print(f"applied: {done.summary}" if done.applied else done.summary)
    return 0


def _usage_exit(parser: argparse.ArgumentParser, code: int = 64) -> argparse.ArgumentParser:
    """A subcommand whose usage errors exit ``code`` (argparse's 2 means "not applied" here)."""
    def error(message: str) -> None:
        parser.print_usage(sys.stderr)
        print(f"{parser.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(code)

    parser.error = error  # type: ignore[method-assign]
    return parser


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
    export = _usage_exit(sub.add_parser(
        "export", help="write the mappings' settings as a YAML file to standard output",
        description="Write the settings of every mapping that is not deleted (what creating "
        "one takes: no ids, references or learned points) as YAML, e.g. `changecal export "
        "--cell bench > bench.yaml`; `changecal apply` takes it back.",
        epilog=EXPORT_EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter))
    export.add_argument("--cell", help="only this cell's mappings (the file then lists the "
                        "cell, so that apply --prune covers it whole)")
    export.add_argument("--mapping", action="append", metavar="NAME",
                        help="only this mapping (repeat for more)")
    export.add_argument("--url", help=SERVICE_HELP)
    export.set_defaults(func=cmd_export)
    apply = _usage_exit(sub.add_parser(
        "apply", help="make the mappings what a YAML file says (shows the difference first)",
        description="Make the service's mappings what FILE says (`-` for standard input): "
        "mappings are matched by name; new ones are created, differing settings changed, and "
        "with --prune the mappings of the file's cells that it does not name are deleted. The "
        "difference is shown first and applied with --yes, or after asking on a terminal; "
        "every problem of the file is listed with its path. All changes are made in one "
        "transaction of the service: the whole file or nothing. The same file applied "
        "again changes nothing. Talks to the running service over HTTP (--url).",
        epilog=APPLY_EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter))
    apply.add_argument("file", metavar="FILE")
    apply.add_argument("--dry-run", action="store_true",
                       help="only show the difference (exit 2 when there is one)")
    apply.add_argument("--yes", "-y", action="store_true", help="apply without asking")
    apply.add_argument("--prune", action="store_true",
                       help="also delete the mappings of the file's cells it does not name "
                            "(the cells under `cells:`, else those of its mappings)")
    apply.add_argument("--url", help=SERVICE_HELP)
    apply.set_defaults(func=cmd_apply)
    args, extra = parser.parse_known_args(argv)
    if extra:
        message = f"unrecognized arguments: {' '.join(extra)}"
        if args.func in (cmd_export, cmd_apply):
            (export if args.func is cmd_export else apply).error(message)
        parser.error(message)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
