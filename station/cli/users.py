"""`station users`: the dashboard's users from the server's command line. This is how the first admin comes
to exist (the web API needs an admin to create users), and how an admin locked out gets back in.

    station users create-admin ada                  # asks for the password twice
    echo "$PW" | station users create-admin ada --password-stdin
    station users add olga --role operator          # asks, or --password-stdin, or --generate-password
    station users list
    station users disable olga
    station users enable olga                       # may log in again; old tokens stay revoked
    station users token line-bot --label ci         # prints the token, once

Every change is audited in the records store's hash chain, with `cli:<os user>` as the actor."""

from __future__ import annotations

import argparse
import getpass
import json
import os
import re
import secrets
import sys
from datetime import timedelta

from db.models import ROLES
from web.security import USERNAME_PATTERN, USERNAME_RULE, Passwords, password_problem


def _db_default() -> str:
    from db.engine import default_url

    # the same store `station run`, `serve` and `web` use by default ($STATION_DB, else ./var/records.sqlite)
    return os.environ.get("NTARS_DB") or default_url()


def _username(value: str) -> str:
    if not re.fullmatch(USERNAME_PATTERN, value):
        raise argparse.ArgumentTypeError(f"{value!r}: a username has {USERNAME_RULE}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register `users` and its commands on an argparse subparsers object; each sets `func(args) -> exit code`."""
    p = subparsers.add_parser("users", help="dashboard users and API tokens", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--db", default=_db_default(), metavar="URL",
                   help="the records store (env NTARS_DB, else $STATION_DB, else ./var/records.sqlite)")
    # --db is accepted after the command too; SUPPRESS keeps a leaf's absent option from hiding the parent's
    db_after = argparse.ArgumentParser(add_help=False)
    db_after.add_argument("--db", default=argparse.SUPPRESS, metavar="URL", help="the records store")
    sub = p.add_subparsers(dest="users_cmd", required=True, metavar="COMMAND")

    def password_options(cmd: argparse.ArgumentParser, generate: bool) -> None:
        how = cmd.add_mutually_exclusive_group()
        how.add_argument("--password-stdin", action="store_true",
                         help="read the password from the first line of standard input")
        if generate:
            how.add_argument("--generate-password", action="store_true",
                             help="make a random password and print it once")

    c = sub.add_parser("create-admin", parents=[db_after], help="create an admin (the first one, or another)")
    c.add_argument("username", type=_username)
    password_options(c, generate=False)
    c.set_defaults(func=cmd_create_admin)

    a = sub.add_parser("add", parents=[db_after], help="create a user with a role")
    a.add_argument("username", type=_username)
    a.add_argument("--role", required=True, choices=ROLES)
    a.add_argument("--station", default=None, metavar="NAME",
                   help="role station only: the one station the account reports as (it gets no password)")
    password_options(a, generate=True)
    a.set_defaults(func=cmd_add)

    ls = sub.add_parser("list", parents=[db_after], help="list the users")
    ls.add_argument("--json", action="store_true")
    ls.set_defaults(func=cmd_list)

    d = sub.add_parser("disable", parents=[db_after], help="disable a user (their tokens stop working)")
    d.add_argument("username", type=_username)
    d.set_defaults(func=cmd_disable)

    en = sub.add_parser("enable", parents=[db_after], help="enable a disabled user (old tokens stay revoked)")
    en.add_argument("username", type=_username)
    en.set_defaults(func=cmd_enable)

    t = sub.add_parser("token", parents=[db_after], help="issue an API token to a user; it is printed once")
    t.add_argument("username", type=_username)
    t.add_argument("--label", required=True, help="what the token is for")
    t.add_argument("--expires-days", type=int, default=None, metavar="N", help="default: until revoked")
    t.set_defaults(func=cmd_token)
    return p


def _actor() -> str:
    try:
        return f"cli:{getpass.getuser()}"
    except Exception:  # no login name in a container: still say where the change came from
        return "cli"


def _open(args):
    from db.store import RecordStore

    return RecordStore(args.db)


def _fail(message: str) -> int:
    print(f"station users: {message}", file=sys.stderr)
    return 1


def _read_password(args, username: str) -> str | None:
    """The new password, or None after printing why not."""
    if getattr(args, "generate_password", False):
        return secrets.token_urlsafe(12)
    if args.password_stdin:
        pw = sys.stdin.readline().rstrip("\r\n")
    else:
        pw = getpass.getpass(f"password for {username}: ")
        if getpass.getpass("again: ") != pw:
            _fail("the two passwords differ")
            return None
    problem = password_problem(pw, username)
    if problem:
        _fail(problem)
        return None
    return pw


def _create(args, role: str) -> int:
    station = getattr(args, "station", None)
    if (role == "station") != (station is not None):
        return _fail("--role station needs --station NAME, and only it takes one")
    if role == "station":
        password_hash = "!"  # no argon2 hash: a station account has no password and logs in only with its token
    else:
        password = _read_password(args, args.username)
        if password is None:
            return 1
        password_hash = Passwords().hash(password)
    store = _open(args)
    try:
        if store.get_user(args.username) is not None:
            return _fail(f"user {args.username!r} already exists")
        try:
            store.create_user(args.username, role, password_hash, actor=_actor(), station=station)
        except ValueError as exc:
            return _fail(str(exc))
    finally:
        store.close()
    print(f"created {role} {args.username}" + (f" for station {station}" if station else ""))
    if role != "station" and getattr(args, "generate_password", False):
        print(f"password: {password}")
    return 0


def cmd_create_admin(args) -> int:
    return _create(args, "admin")


def cmd_add(args) -> int:
    return _create(args, args.role)


def cmd_list(args) -> int:
    store = _open(args)
    try:
        rows = store.list_users()
    finally:
        store.close()
    if args.json:
        print(json.dumps([{k: (v.isoformat() if hasattr(v, "isoformat") else v) for k, v in r.items()}
                          for r in rows], indent=2))
        return 0
    print(f"{'USERNAME':<32} {'ROLE':<11} {'CREATED':<20} DISABLED")
    for r in rows:
        disabled = r["disabled_at"].strftime("%Y-%m-%d %H:%M") if r["disabled_at"] else "-"
        print(f"{r['username']:<32} {r['role']:<11} {r['created_at'].strftime('%Y-%m-%d %H:%M'):<20} {disabled}")
    return 0


def cmd_disable(args) -> int:
    return _set_disabled(args, True, "(a running dashboard ends their sessions within seconds)")


def cmd_enable(args) -> int:
    return _set_disabled(args, False, "; tokens issued before the disable stay revoked")


def _set_disabled(args, disable: bool, note: str) -> int:
    store = _open(args)
    try:
        user = store.get_user(args.username)
        if user is None:
            return _fail(f"no user {args.username!r}")
        if (user["disabled_at"] is None) == disable:  # already so: nothing to change, nothing to audit
            (store.disable_user if disable else store.enable_user)(args.username, actor=_actor())
    finally:
        store.close()
    print(f"{'disabled' if disable else 'enabled'} {args.username}{' ' if disable else ''}{note}")
    return 0


def cmd_token(args) -> int:
    if args.expires_days is not None and args.expires_days < 1:
        return _fail("--expires-days must be at least 1")
    if not args.label.strip() or len(args.label) > 128:
        return _fail("--label must have 1 to 128 characters")
    store = _open(args)
    try:
        user = store.get_user(args.username)
        if user is None:
            return _fail(f"no user {args.username!r}")
        if user["disabled_at"] is not None:
            return _fail(f"{args.username!r} is disabled")
        expires = store.clock() + timedelta(days=args.expires_days) if args.expires_days else None
        token = store.create_api_token(args.username, args.label, actor=_actor(), expires_at=expires)
    finally:
        store.close()
    # the token alone on stdout, so `TOKEN=$(station users token ...)` works; the note goes to stderr
    print(token)
    print("this token is shown once; send it as 'Authorization: Bearer <token>'", file=sys.stderr)
    return 0
