"""The dashboard's FastAPI application: the JSON API under /api/v1, the pages, /healthz.

`create_app` takes the records store and the line hub so the demo can share them with an in-process
station; `station web` builds both from a WebConfig."""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from web.config import WebConfig
from web.security import Passwords, Sessions

STATIC = Path(__file__).parent / "static"


def create_app(cfg: WebConfig, store, hub=None, passwords: Passwords | None = None) -> FastAPI:
    from web.hub import LineHub

    # /openapi.json and /api/docs are web/api_docs.py's: behind a login unless cfg.public_api_docs
    app = FastAPI(title="NT-ARS calibration line", version="1", openapi_url=None, docs_url=None, redoc_url=None,
                  description="Line status, runs, batches, records, analytics and users of the NT-ARS "
                              "end-of-line calibration line. Browsers use a session cookie plus the "
                              "X-CSRF-Token header; automation uses `Authorization: Bearer <token>`.")
    app.state.cfg = cfg
    app.state.store = store
    app.state.hub = hub or LineHub(offline_after_s=cfg.offline_after_s)
    from db.batches import BatchQueue
    from web.batches import BatchDispatcher
    from web.refusals import Refusals

    app.state.refusals = Refusals(store)
    app.state.batches = BatchQueue(store)
    if hasattr(app.state.hub, "dispatchers"):
        app.state.hub.dispatchers.append(BatchDispatcher(app.state.batches, refusals=app.state.refusals))
    app.state.sessions = Sessions(cfg.session_ttl_s)
    app.state.passwords = passwords or Passwords()
    from web.routes import include_all

    include_all(app)
    from web import api_docs

    api_docs.mount(app, public=cfg.public_api_docs)
    # the decorator form: Starlette types add_exception_handler's handler as taking any Exception
    app.exception_handler(RequestValidationError)(_validation_error)
    from web.headers import SecurityHeaders
    from web.limits import BodyLimit

    app.add_middleware(BodyLimit, default_bytes=cfg.max_body_bytes,
                       per_path={"/api/v1/batches": cfg.max_batch_body_bytes})
    app.add_middleware(SecurityHeaders, hsts_max_age_s=cfg.hsts_max_age_s if cfg.https else None)
    return app


SECRET_FIELDS = ("password", "token", "secret")


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 answer, less the echo of secret fields: a mistyped password must not come back in the
    response (or land in a proxy's log)."""
    errors = []
    for e in exc.errors():
        e = dict(e)
        if any(any(word in str(part).lower() for word in SECRET_FIELDS) for part in e.get("loc", ())):
            e.pop("input", None)
            e.pop("ctx", None)
        errors.append(e)
    return JSONResponse({"detail": jsonable_encoder(errors)}, status_code=422)
