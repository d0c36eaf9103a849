"""Log in and out, and who am I."""

from __future__ import annotations

import math
import time

from fastapi import APIRouter, HTTPException, Request, Response
from pydantic import BaseModel, Field

from web.permissions import ROLE_PERMISSIONS
from web.security import CSRF_COOKIE, PASSWORD_MAX, SESSION_COOKIE, authenticate

router = APIRouter(prefix="/api/v1", tags=["session"])

# no control characters: they are never in a username, and PostgreSQL refuses NUL in text
_PRINTABLE = r"^[^\x00-\x1f\x7f]+$"


class Login(BaseModel):
    username: str = Field(min_length=1, max_length=64, pattern=_PRINTABLE)
    password: str = Field(min_length=1, max_length=PASSWORD_MAX)


class Me(BaseModel):
    username: str
    role: str
    via: str = Field(description='"session" (a browser\'s cookie) or "token" (a bearer token)')
    permissions: list[str]
    csrf_token: str | None = Field(None, description="echo in X-CSRF-Token on every unsafe request")
    expires_in_s: float | None = Field(None, description="the session ends this many seconds from now")


class Problem(BaseModel):
    detail: str


@router.post("/session", response_model=Me, summary="Log in with a username and password",
             responses={401: {"model": Problem, "description": "wrong username or password, or a disabled user"},
                        429: {"model": Problem, "description": "too many failed logins for this username; "
                                                               "see Retry-After"}})
def login(body: Login, request: Request, response: Response) -> Me:
    st = request.app.state
    throttle = st.sessions.throttle
    address = request.client.host if request.client else None
    # counted before the password is checked, atomically: simultaneous guesses cannot all get through
    wait, ticket = throttle.attempt(body.username, address)
    if wait is not None:
        raise HTTPException(429, f"too many failed logins for {body.username!r} or from this address: try again "
                                 f"in {wait} s", headers={"Retry-After": str(wait)})
    user = st.store.get_user(body.username)
    stored = user.get("password_hash") if user else None
    # a station account never holds a session: it reports with its token, and a person must not log in as it
    if (not st.passwords.verify(stored, body.password) or user is None or user.get("disabled_at")
            or user["role"] == "station"):
        # one answer for all three, so the login does not tell who exists or who is disabled
        raise HTTPException(401, "wrong username or password")
    throttle.succeeded(body.username, address, ticket)
    token, s = st.sessions.create(user["username"], user["role"])
    secure = st.cfg.https  # behind TLS the cookies never go out over plain HTTP
    max_age = max(1, math.ceil(st.sessions.ttl_s))  # 0 would tell the browser to drop the cookie at once
    response.set_cookie(SESSION_COOKIE, token, max_age=max_age, httponly=True, samesite="strict", secure=secure,
                        path="/")
    response.set_cookie(CSRF_COOKIE, s.csrf, max_age=max_age, httponly=False, samesite="strict", secure=secure,
                        path="/")
    return Me(username=s.username, role=s.role, via="session", permissions=sorted(ROLE_PERMISSIONS[s.role]),
              csrf_token=s.csrf, expires_in_s=round(st.sessions.ttl_s, 1))


@router.delete("/session", status_code=204, summary="Log out (ends the session; needs X-CSRF-Token)",
               responses={403: {"model": Problem, "description": "CSRF token missing or wrong"}})
def logout(request: Request, response: Response) -> Response:
    p = authenticate(request)  # checks CSRF: a forged request must not log anyone out
    if p is not None and p.via == "session":
        request.app.state.sessions.drop(request.cookies.get(SESSION_COOKIE))
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    response.status_code = 204
    return response


@router.get("/session", response_model=Me, summary="The logged-in user, their role and permissions",
            responses={401: {"model": Problem, "description": "not logged in"}})
def me(request: Request) -> Me:
    p = authenticate(request)
    if p is None:
        raise HTTPException(401, "not logged in")
    s = request.app.state.sessions.get(request.cookies.get(SESSION_COOKIE)) if p.via == "session" else None
    return Me(username=p.username, role=p.role, via=p.via, permissions=sorted(ROLE_PERMISSIONS.get(p.role, ())),
              csrf_token=s.csrf if s else None, expires_in_s=round(s.expires - time.time(), 1) if s else None)
