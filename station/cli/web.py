"""`station web`: the line's dashboard on its own (for a line of several station processes)."""

from __future__ import annotations

import os
import sys
from pathlib import Path


def add_parser(sub) -> None:
    w = sub.add_parser("web", help="run the line's dashboard and HTTP API")
    w.add_argument("--db", default=None, help="records store URL (default $STATION_DB, else SQLite in ./var)")
    w.add_argument("--host", default=os.environ.get("NTARS_WEB_HOST", "127.0.0.1"))
    w.add_argument("--port", type=int, default=int(os.environ.get("NTARS_WEB_PORT", "8080")))
    w.add_argument("--recordings", action="append", default=[], metavar="DIR",
                   help="a directory recordings may be served from (the stations' data dirs); repeatable")
    w.add_argument("--offline-after", type=float, default=3.0, help="seconds of silence before a station is offline")
    w.add_argument("--https", "--secure-cookies", dest="https", action="store_true",
                   default=os.environ.get("NTARS_WEB_HTTPS", "") not in ("", "0"),
                   help="reached over HTTPS (a TLS proxy or --tls-cert): Secure cookies and HSTS ($NTARS_WEB_HTTPS=1)")
    w.add_argument("--tls-cert", default=None, help="serve HTTPS itself: the PEM certificate chain (with --tls-key)")
    w.add_argument("--tls-key", default=None, help="the PEM private key of --tls-cert")
    w.add_argument("--trusted-proxy", action="append", metavar="ADDR",
                   default=[a for a in os.environ.get("NTARS_WEB_TRUSTED_PROXIES", "").replace(",", " ").split()],
                   help="the TLS proxy's address (IP or CIDR): only its X-Forwarded-For is believed; repeatable")
    w.add_argument("--max-body-mib", type=float, default=2.0, help="largest request body, MiB (413 beyond)")
    w.add_argument("--max-batch-body-mib", type=float, default=8.0,
                   help="largest batch submission (POST /api/v1/batches), MiB")
    w.add_argument("--public-api-docs", action="store_true", help="serve /openapi.json and /api/docs without login")
    w.set_defaults(func=web_command)


def web_command(args) -> int:
    import uvicorn

    from db.engine import default_url
    from db.store import RecordStore
    from web.app import create_app
    from web.config import WebConfig

    url = args.db or default_url()
    try:
        store = RecordStore(url)
    except Exception as exc:
        print(f"station: cannot open the records store {url}: {exc}", file=sys.stderr)
        return 1
    from pydantic import ValidationError

    try:
        cfg = WebConfig(db_url=url, host=args.host, port=args.port, offline_after_s=args.offline_after,
                        https=args.https, tls_cert=args.tls_cert, tls_key=args.tls_key,
                        trusted_proxies=args.trusted_proxy, max_body_bytes=int(args.max_body_mib * 1024 * 1024),
                        max_batch_body_bytes=int(args.max_batch_body_mib * 1024 * 1024),
                        public_api_docs=args.public_api_docs,
                        recordings_roots=[Path(p) for p in args.recordings] or [Path("var")])
    except ValidationError as exc:
        store.close()
        err = exc.errors()[0]
        where = f"{err['loc'][0]}: " if err["loc"] else ""  # a rule across fields has no one field
        print(f"station web: {where}{err['msg']}", file=sys.stderr)
        return 2
    app = create_app(cfg, store)
    from web.serving import server_config

    try:
        uvicorn.Server(server_config(app, cfg)).run()
    finally:
        store.close()
    return 0
