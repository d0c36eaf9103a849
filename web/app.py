"""The dashboard's FastAPI application: the JSON API under /api/v1, the pages, /healthz.

`create_app` takes the records store and the line hub so the demo can share them with an in-process
station; `station web` builds both from a WebConfig."""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI

from web.config import WebConfig
from web.security import Passwords, Sessions

STATIC = Path(__file__).parent / "static"


def create_app(cfg: WebConfig, store, hub=None, passwords: Passwords | None = None) -> FastAPI:
    from web.hub import LineHub

    app = FastAPI(title="NT-ARS calibration line", version="1", openapi_url="/openapi.json",
                  docs_url="/api/docs", redoc_url=None,
                  description="Line status, runs, batches, records, analytics and users of the NT-ARS "
                              "end-of-line calibration line. Browsers use a session cookie plus the "
                              "X-CSRF-Token header; automation uses `Authorization: Bearer <token>`.")
    app.state.cfg = cfg
    app.state.store = store
    app.state.hub = hub or LineHub(offline_after_s=cfg.offline_after_s)
    from db.batches import BatchQueue
    from web.batches import BatchDispatcher

    app.state.batches = BatchQueue(store)
    if hasattr(app.state.hub, "dispatchers"):
        app.state.hub.dispatchers.append(BatchDispatcher(app.state.batches))
    app.state.sessions = Sessions(cfg.session_ttl_s)
    app.state.passwords = passwords or Passwords()
    from web.routes import include_all

    include_all(app)
    return app
