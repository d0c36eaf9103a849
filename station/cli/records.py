"""`station records ...`: show, export, verify, heads, status, forward-status, migrate, grant (the records
store's own logic is db's: db.store, db.queries, db.export, db.verify, db.roles)."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy.engine import make_url

from db.engine import default_url, redact
from db.export import export_csv, export_json
from db.forward import forward_status
from db.queries import RunFilter, runs_by_serial
from db.store import RecordStore
from db.verify import parse_head
from station.recipes.words import explain


def _when(text: str) -> datetime:
    t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    return t.replace(tzinfo=UTC) if t.tzinfo is None else t.astimezone(UTC)  # naive input is taken as UTC


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("records", help="calibration records: show, export, verify")
    p.add_argument(
        "--db", default=None, help="database URL (default: $STATION_DB, else SQLite in the data dir)"
    )
    p.add_argument(
        "--data-dir", default=None, help="station data directory (default: $STATION_DATA_DIR or ./var)"
    )
    p.add_argument(
        "--create", action="store_true",
        help="create an empty SQLite store when there is none (otherwise a missing store is an error)",
    )
    p.set_defaults(func=run_records)
    sub = p.add_subparsers(dest="records_cmd", required=True)

    s = sub.add_parser("show", help="every attempt of one unit, its status and dispositions")
    s.add_argument("serial")
    s.add_argument("--json", action="store_true", help="the complete records as JSON")

    e = sub.add_parser("export", help="export runs matching filters")
    e.add_argument("--format", choices=("csv", "json"), required=True)
    e.add_argument("--serial")
    e.add_argument("--since", type=_when, help="ISO 8601, UTC if no offset (started_at >= since)")
    e.add_argument("--until", type=_when, help="ISO 8601, UTC if no offset (started_at < until)")
    e.add_argument("--station")
    e.add_argument("--recipe")
    e.add_argument("--outcome", choices=("PASS", "FAIL", "ERROR", "ABORTED", "INTERRUPTED"))
    e.add_argument("--out", help="output file (default: stdout)")

    v = sub.add_parser("verify", help="check the hash chain; exit 1 naming the first bad row")
    v.add_argument("--head-out", help="write the verified chain head (JSON) to this file, to keep elsewhere")
    v.add_argument(
        "--expect-head", help="SEQ:HASH, or a file written by --head-out, that must still be intact"
    )
    v.add_argument("--heads-file", help="the stations' signed heads file to check too (default: "
                                        "$STATION_HEADS_FILE, else <data dir>.heads.jsonl beside the data dir)")
    v.add_argument("--chain", choices=("local", "central"),
                   help="which chain of the heads file this database is (default: local for the data dir's "
                        "own store, central for any other --db)")

    sub.add_parser("heads", help="print the latest chain head (SEQ:HASH)")
    st = sub.add_parser("status", help="a unit's current status under the retest policy")
    st.add_argument("serial")
    sub.add_parser("forward-status", help="store-and-forward queue: pending runs, since when, last error")
    sub.add_parser("migrate", help="bring the schema up to date (on PostgreSQL: as the owner role)")
    g = sub.add_parser("grant", help="PostgreSQL, as the owner: give the dashboard's and stations' login roles "
                                     "their privileges (INSERT and SELECT on records, nothing more); after migrate")
    g.add_argument("--dashboard", action="append", default=[], metavar="ROLE", help="the dashboard's login role")
    g.add_argument("--station", action="append", default=[], metavar="ROLE=STATION",
                   help="a station's login role and the station it is (it may write that station's runs only)")
    return p


class CliError(Exception):
    """A problem the user can fix, said in one line."""


def _open(args) -> RecordStore:
    url = args.db or default_url(args.data_dir)
    try:
        u = make_url(url)
    except Exception as exc:
        raise CliError(f"not a database URL: {url!r}") from exc
    if u.get_backend_name() == "sqlite" and u.database not in (None, "", ":memory:"):
        path = Path(u.database)
        # a mistyped --data-dir must not quietly become a new, empty store that "verifies" fine
        if not path.exists() and not getattr(args, "create", False):
            raise CliError(f"no records store at {path} (wrong --data-dir or --db? --create makes an empty one)")
    try:
        return RecordStore(url, create_dir=bool(getattr(args, "create", False)))
    except Exception as exc:
        text = str(getattr(exc, "orig", None) or exc).strip().splitlines()
        raise CliError(f"cannot open the records store {redact(url)}: {text[0] if text else type(exc).__name__}") \
            from exc


def _expect(text: str | None) -> str | None:
    if text and os.path.exists(text):
        try:
            return json.loads(Path(text).read_text())["head"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CliError(f"--expect-head {text}: not a head file written by --head-out ({exc})") from exc
    if text:
        try:
            parse_head(text)
        except ValueError:
            raise CliError(f"--expect-head {text!r}: expected SEQ:SHA256 or a file written by --head-out") from None
    return text


def _show(store: RecordStore, args) -> int:
    with store.engine.connect() as conn:
        records = runs_by_serial(conn, args.serial)
    status = store.unit_status(args.serial)
    if args.json:
        print(
            json.dumps({"status": status.model_dump(mode="json"), "runs": records}, indent=2, sort_keys=True)
        )
        return 0 if records else 1
    print(f"{args.serial}: {status.status} ({status.reason}); {status.attempts} attempt(s)")
    for r in records:
        eff = "" if r["effective_outcome"] == r["outcome"] else f" -> {r['effective_outcome']}"
        print(
            f"  #{r['attempt']} {r['run_id']} {r['started_at']} {r['station']}/{r['bay']}/{r['slot']} "
            f"{r['recipe_name']} {r['recipe_version']} op={r['operator']} fixture={r['fixture_id']}: "
            f"{r['outcome']}{eff}"
            + (f" [{r['failure_code']}] {r['failure_message'] or ''}" if r["failure_code"] else "")
        )
        if (said := explain(r["failure_code"], r["measurements"])) is not None:
            print(f"      {said.line()}")
        for m in r["measurements"]:
            if m["outcome"] == "FAIL":
                print(f"      FAIL {m['name']} = {m['value']} {m['unit']} (limits {m['low']} .. {m['high']})")
        for d in r["dispositions"]:
            print(
                f"      {d['kind']} by {d['actor']} at {d['at']}: {d['justification']}"
                + (f" (outcome {d['new_outcome']})" if d["new_outcome"] else "")
            )
        print(
            f"      mcap {r['mcap_path']} sha256={r['mcap_sha256']} size={r['mcap_size']};"
            f" chain seq {r['chain']['seq']}"
        )
    if not records:
        print(f"no runs stored for {args.serial}", file=sys.stderr)
        return 1
    return 0


def _export(store: RecordStore, args) -> int:
    f = RunFilter(
        serial=args.serial,
        since=args.since,
        until=args.until,
        station=args.station,
        recipe=args.recipe,
        outcome=args.outcome,
    )
    head = store.chain_head()
    with contextlib.ExitStack() as stack:
        out = stack.enter_context(open(args.out, "w", newline="")) if args.out else sys.stdout
        conn = stack.enter_context(store.engine.connect())
        if args.format == "json":
            n = export_json(conn, f, out, head.model_dump() if head else None)
        else:
            n = export_csv(conn, f, out)
    print(f"exported {n} run(s)", file=sys.stderr)
    return 0


def _verify(store: RecordStore, args) -> int:
    from db.signing import default_heads_file

    data_dir = Path(args.data_dir or os.environ.get("STATION_DATA_DIR") or "var")
    own = make_url(default_url(data_dir)) == make_url(args.db or default_url(data_dir))
    chain_name = args.chain or ("local" if own and store.dialect == "sqlite" else "central")
    res = store.verify(_expect(args.expect_head), args.heads_file or default_heads_file(data_dir), chain_name)
    if not res.ok:
        print(f"verify FAILED after {res.rows} good row(s): {res.problem}")
        return 1
    head = res.head
    text = f"{head.seq}:{head.row_hash}" if head else "0:" + "0" * 64
    print(f"verify ok: {res.runs} run(s), {res.audit_events} audit event(s), {res.fixture_models} fixture "
          f"model(s), {res.fixture_checks} fixture check(s), {res.signed_heads} signed head(s); head {text}")
    for note in res.notes:
        print(f"  {note}")
    if args.head_out:
        doc = {
            "head": text,
            "table": head.table if head else None,
            "row_id": head.row_id if head else None,
            "verified_at": datetime.now(UTC).isoformat(),
            "database": redact(store.url),
        }
        Path(args.head_out).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


def _grant(store: RecordStore, args) -> int:
    from db.roles import grant, station_binding

    if not (args.dashboard or args.station):
        raise CliError("grant: name at least one --dashboard or --station role")
    if store.dialect != "postgresql":
        raise CliError("grant: database roles are PostgreSQL's (this store is SQLite)")
    try:
        stations = dict(station_binding(s) for s in args.station)
        with store.engine.begin() as conn:
            grant(conn, dashboard=args.dashboard, station=stations)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    except Exception as exc:
        text = str(getattr(exc, "orig", None) or exc).strip().splitlines()
        raise CliError(f"grant failed (run it as the owner role, after migrate): {text[0] if text else exc}") \
            from exc
    for role in args.dashboard:
        print(f"granted dashboard privileges to {role}")
    for role, name in stations.items():
        print(f"granted station privileges to {role}, bound to the station {name}")
    return 0


def run_records(args) -> int:
    try:
        store = _open(args)
    except CliError as exc:
        print(f"station records: {exc}", file=sys.stderr)
        return 2
    try:
        return _dispatch(store, args)
    except CliError as exc:
        print(f"station records: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"station records: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return 1
    finally:
        store.close()


def _dispatch(store: RecordStore, args) -> int:
    cmd = args.records_cmd
    if cmd == "show":
        return _show(store, args)
    if cmd == "export":
        return _export(store, args)
    if cmd == "verify":
        return _verify(store, args)
    if cmd == "heads":
        head = store.chain_head()
        print(f"{head.seq}:{head.row_hash}" if head else "0:" + "0" * 64)
        return 0
    if cmd == "status":
        print(json.dumps(store.unit_status(args.serial).model_dump(mode="json"), indent=2))
        return 0
    if cmd == "migrate":  # opening the store has migrated it
        from db.engine import current_revision

        print(f"schema at revision {current_revision(store.engine)}")
        return 0
    if cmd == "grant":
        return _grant(store, args)
    with store.engine.connect() as conn:
        rows = forward_status(conn)
    print(json.dumps(rows, indent=2, default=str) if rows else "no forwarding target configured")
    return 0

