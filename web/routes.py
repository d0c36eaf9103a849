"""Every router of the dashboard, in one place."""

from __future__ import annotations

from fastapi import FastAPI


def include_all(app: FastAPI) -> None:
    from web import pages
    from web.api import analytics, audit, batches, exports, fixtures, health, line, records, session, stations, users

    for module in (health, session, users, line, stations, batches, records, audit, exports, analytics, fixtures):
        app.include_router(module.router)
    pages.mount(app)
