"""Log in and out, and who am I."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response
from pydantic import BaseModel, Field

from web.permissions import ROLE_PERMISSIONS
from web.security import CSRF_COOKIE, SESSION_COOKIE, authenticate

router = APIRouter(prefix="/api/v1", tags=["session"])


class Login(BaseModel):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=1024)


class Me(BaseModel):
    username: str
    role: str
    via: str
    permissions: list[str]
    csrf_token: str | None = None


@router.post("/session", response_model=Me, summary="Log in with a username and password")
def login(body: Login, request: Request, response: Response) -> Me:
    st = request.app.state
    user = st.store.get_user(body.username)
    stored = user.get("password_hash") if user else None
    if not st.passwords.verify(stored, body.password) or user is None or user.get("disabled_at"):
        raise HTTPException(401, "wrong username or password")
    token, s = st.sessions.create(user["username"], user["role"])
    secure = st.cfg.secure_cookies
    response.set_cookie(SESSION_COOKIE, token, httponly=True, samesite="strict", secure=secure, path="/")
    response.set_cookie(CSRF_COOKIE, s.csrf, httponly=False, samesite="strict", secure=secure, path="/")
    return Me(username=s.username, role=s.role, via="session", permissions=sorted(ROLE_PERMISSIONS[s.role]),
              csrf_token=s.csrf)


@router.delete("/session", status_code=204, summary="Log out")
def logout(request: Request, response: Response) -> Response:
    p = authenticate(request)  # checks CSRF: a forged request must not log anyone out
    if p is not None and p.via == "session":
        request.app.state.sessions.drop(request.cookies.get(SESSION_COOKIE))
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    response.status_code = 204
    return response


@router.get("/session", response_model=Me, summary="The logged-in user, their role and permissions")
def me(request: Request) -> Me:
    p = authenticate(request)
    if p is None:
        raise HTTPException(401, "not logged in")
    s = request.app.state.sessions.get(request.cookies.get(SESSION_COOKIE)) if p.via == "session" else None
    return Me(username=p.username, role=p.role, via=p.via, permissions=sorted(ROLE_PERMISSIONS.get(p.role, ())),
              csrf_token=s.csrf if s else None)
