"""`/openapi.json` and `/api/docs` behind a login by default: the API's map is for its users, not for anyone
on the line's network. `station web --public-api-docs` serves them without one."""

from __future__ import annotations

from fastapi import FastAPI, HTTPException, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse

from web.security import authenticate


def mount(app: FastAPI, public: bool) -> None:
    def check(request: Request) -> None:
        if not public and authenticate(request) is None:
            raise HTTPException(401, "log in first: the API description is for the dashboard's users",
                                headers={"WWW-Authenticate": "Bearer"})

    @app.get("/openapi.json", include_in_schema=False)
    def openapi(request: Request) -> JSONResponse:
        check(request)
        return JSONResponse(app.openapi())

    @app.get("/api/docs", include_in_schema=False)
    def docs(request: Request) -> HTMLResponse:
        check(request)  # a browser's session cookie also reaches /openapi.json from the page
        return get_swagger_ui_html(openapi_url="/openapi.json", title=f"{app.title} - API")
