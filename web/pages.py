"""The pages: static HTML that calls the JSON API (so the API covers everything a page does). A page asked
for without a session goes to the login page; the API itself still checks every request."""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from web.security import SESSION_COOKIE

STATIC = Path(__file__).parent / "static"
# path -> page file; `{serial}`/`{run_id}` pages read their parameter from location in the script
PAGES: dict[str, str] = {
    "/": "line.html",
    "/operator": "operator.html",
    "/records": "records.html",
    "/units/{serial}": "unit.html",
    "/runs/{run_id}": "run.html",
    "/quality": "quality.html",
    "/admin": "admin.html",
    "/fixtures/{fixture_id}": "fixture.html",
}


def mount(app: FastAPI) -> None:
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> FileResponse:
        # browsers ask every page's origin for it, logged in or not; a day's cache spares the line TV the requests
        return FileResponse(STATIC / "favicon.ico", media_type="image/x-icon",
                            headers={"Cache-Control": "public, max-age=86400"})

    @app.get("/login", include_in_schema=False)
    def login_page() -> FileResponse:
        return FileResponse(STATIC / "login.html", headers={"Cache-Control": "no-store"})

    for path, name in PAGES.items():
        app.add_api_route(path, _page(name), methods=["GET"], include_in_schema=False)


def _page(name: str):
    def serve(request: Request):
        if request.app.state.sessions.get(request.cookies.get(SESSION_COOKIE)) is None:
            return RedirectResponse(f"/login?next={request.url.path}", status_code=303)
        return FileResponse(STATIC / name, headers={"Cache-Control": "no-store"})

    serve.__name__ = f"page_{name.split('.')[0]}"
    return serve
