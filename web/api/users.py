"""Users and API tokens: list, create, change role, disable, reset a password; issue, list and revoke tokens.

Everything here needs "users.manage" (admins). Tokens are for automation clients, so an admin issues them to
the client's account; there is no self-service, which keeps every credential under one permission. A user
disabled, given another role or a new password loses their sessions at once; a disabled user's tokens stop
working too (the store checks). The store audits every change in the hash chain, with the admin as actor."""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Path, Query, Request, Response
from pydantic import BaseModel, Field, model_validator

from db.models import ROLES
from db.users import TOKEN_ID_LEN, hash_token
from web.security import (
    PASSWORD_MAX,
    PASSWORD_MIN,
    USERNAME_PATTERN,
    USERNAME_RULE,
    Principal,
    password_problem,
    require,
)

router = APIRouter(prefix="/api/v1", tags=["users"])

Role = Literal[ROLES]  # type: ignore[valid-type]  # the store's roles, one list
Username = Annotated[str, Path(pattern=USERNAME_PATTERN, max_length=32, description=USERNAME_RULE)]
TokenId = Annotated[str, Path(pattern=f"^[0-9a-f]{{{TOKEN_ID_LEN}}}$", description="a token's id from the list")]
# a label is shown in lists and the audit trail: printable, and no NUL (PostgreSQL refuses it in text)
LABEL_PATTERN = r"^[^\x00-\x1f\x7f]+$"
Manager = Annotated[Principal, require("users.manage")]


class Problem(BaseModel):
    detail: str


class UserOut(BaseModel):
    username: str
    role: str
    created_at: datetime
    disabled_at: datetime | None = None
    disabled: bool
    station: str | None = None  # a station account's one station


class NewPassword(BaseModel):
    password: str = Field(min_length=PASSWORD_MIN, max_length=PASSWORD_MAX,
                          description=f"at least {PASSWORD_MIN} characters")


class NewUser(NewPassword):
    username: str = Field(pattern=USERNAME_PATTERN, min_length=2, max_length=32, description=USERNAME_RULE)
    role: Role
    station: str | None = Field(None, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$", min_length=1, max_length=64,
                                description="role station only: the one station this account reports as")

    @model_validator(mode="after")
    def _not_the_username(self) -> NewUser:
        problem = password_problem(self.password, self.username)
        if problem:
            raise ValueError(problem)
        if (self.role == "station") != (self.station is not None):
            raise ValueError("a station account (role station) needs `station`, and only it takes one")
        return self


class RoleChange(BaseModel):
    role: Role


class NewToken(BaseModel):
    label: str = Field(min_length=1, max_length=128, pattern=LABEL_PATTERN,
                       description="what the token is for, e.g. the client's name")
    expires_in_days: int | None = Field(None, ge=1, le=3650, description="none: the token lasts until revoked")


class TokenOut(BaseModel):
    id: str
    username: str
    label: str
    created_at: datetime
    expires_at: datetime | None = None
    revoked_at: datetime | None = None
    active: bool


class TokenCreated(TokenOut):
    token: str = Field(description="shown this once; only its SHA-256 is stored")


Responses = dict[int | str, dict[str, Any]]  # a route's `responses`, as FastAPI types them
_NOT_FOUND: Responses = {404: {"model": Problem, "description": "no such user"}}
_CONFLICT: Responses = {409: {"model": Problem, "description": "the change would leave no admin, or is not allowed"}}


def _user_out(u: dict) -> UserOut:
    return UserOut(username=u["username"], role=u["role"], created_at=u["created_at"],
                   disabled_at=u["disabled_at"], disabled=u["disabled_at"] is not None, station=u.get("station"))


def _token_out(t: dict, now: datetime) -> TokenOut:
    active = t["revoked_at"] is None and (t["expires_at"] is None or t["expires_at"] > now)
    return TokenOut(**t, active=active)


def _existing(store, username: str) -> dict:
    u = store.get_user(username)
    if u is None:
        raise HTTPException(404, f"no user {username!r}")
    return u


def _keep_an_admin(store, username: str, acting: Principal) -> None:
    """Refuse to disable or demote the last enabled admin: nobody could manage users afterwards, short of the
    command line on the server."""
    if username == acting.username:
        raise HTTPException(409, "you cannot disable yourself or change your own role; ask another admin")
    admins = [u for u in store.list_users() if u["role"] == "admin" and u["disabled_at"] is None]
    if [u["username"] for u in admins] == [username]:
        raise HTTPException(409, f"{username!r} is the last enabled admin")


@router.get("/users", response_model=list[UserOut], summary="Every user (never their password hashes)")
def list_users(request: Request, p: Manager) -> list[UserOut]:
    return [_user_out(u) for u in request.app.state.store.list_users()]


@router.post("/users", response_model=UserOut, status_code=201, summary="Create a user",
             responses={409: {"model": Problem, "description": "the username is taken"}})
def create_user(body: NewUser, request: Request, p: Manager) -> UserOut:
    st = request.app.state
    if st.store.get_user(body.username) is not None:
        raise HTTPException(409, f"user {body.username!r} already exists")
    try:
        u = st.store.create_user(body.username, body.role, st.passwords.hash(body.password), actor=p.username,
                                 station=body.station)
    except ValueError as exc:  # lost a race with another create of the same name
        raise HTTPException(409, str(exc)) from exc
    return _user_out(u)


@router.get("/users/{username}", response_model=UserOut, summary="One user", responses=_NOT_FOUND)
def get_user(username: Username, request: Request, p: Manager) -> UserOut:
    return _user_out(_existing(request.app.state.store, username))


@router.put("/users/{username}/role", response_model=UserOut, summary="Change a user's role (ends their sessions)",
            responses={**_NOT_FOUND, **_CONFLICT})
def change_role(username: Username, body: RoleChange, request: Request,
                p: Manager) -> UserOut:
    st = request.app.state
    u = _existing(st.store, username)
    if u["role"] == body.role:
        return _user_out(u)
    if u["role"] == "admin":
        _keep_an_admin(st.store, username, p)
    if "station" in (u["role"], body.role):
        raise HTTPException(409, "the station role is neither given nor taken away: create or disable the account")
    u = st.store.set_user_role(username, body.role, actor=p.username)
    st.sessions.drop_user(username)
    return _user_out(u)


@router.post("/users/{username}/disable", response_model=UserOut,
             summary="Disable a user: their sessions end and their tokens stop working",
             responses={**_NOT_FOUND, **_CONFLICT})
def disable_user(username: Username, request: Request, p: Manager) -> UserOut:
    st = request.app.state
    u = _existing(st.store, username)
    if u["disabled_at"] is not None:
        return _user_out(u)  # already disabled: keep the first date
    if u["role"] == "admin" or username == p.username:
        _keep_an_admin(st.store, username, p)
    u = st.store.disable_user(username, actor=p.username)
    st.sessions.drop_user(username)
    return _user_out(u)


@router.post("/users/{username}/enable", response_model=UserOut,
             summary="Enable a disabled user: they may log in again; their old tokens stay revoked",
             responses=_NOT_FOUND)
def enable_user(username: Username, request: Request, p: Manager) -> UserOut:
    st = request.app.state
    u = _existing(st.store, username)
    if u["disabled_at"] is None:
        return _user_out(u)
    return _user_out(st.store.enable_user(username, actor=p.username))


@router.put("/users/{username}/password", status_code=204, summary="Set a user's password (ends their sessions)",
            responses=_NOT_FOUND)
def reset_password(username: Username, body: NewPassword, request: Request,
                   p: Manager) -> Response:
    st = request.app.state
    _existing(st.store, username)
    problem = password_problem(body.password, username)
    if problem:
        raise HTTPException(422, problem)
    st.store.set_password_hash(username, st.passwords.hash(body.password), actor=p.username)
    st.sessions.drop_user(username)
    return Response(status_code=204)


@router.get("/tokens", response_model=list[TokenOut], summary="API tokens (never their values), newest first")
def list_tokens(request: Request, p: Manager,
                username: Annotated[str | None, Query(pattern=USERNAME_PATTERN, max_length=32)] = None,
                active: Annotated[bool | None, Query(description="only active (true) or inactive (false)")] = None,
                ) -> list[TokenOut]:
    st = request.app.state
    now = st.store.clock()
    out = [_token_out(t, now) for t in st.store.list_api_tokens(username)]
    return [t for t in out if active is None or t.active == active]


@router.post("/users/{username}/tokens", response_model=TokenCreated, status_code=201,
             summary="Issue an API token to a user (the token is in this answer only)", responses=_NOT_FOUND)
def create_token(username: Username, body: NewToken, request: Request,
                 p: Manager) -> TokenCreated:
    st = request.app.state
    u = _existing(st.store, username)
    if u["disabled_at"] is not None:
        raise HTTPException(409, f"{username!r} is disabled")
    expires = st.store.clock() + timedelta(days=body.expires_in_days) if body.expires_in_days else None
    token = st.store.create_api_token(username, body.label, actor=p.username, expires_at=expires)
    token_id = hash_token(token)[:TOKEN_ID_LEN]
    (t,) = [t for t in st.store.list_api_tokens(username) if t["id"] == token_id]
    return TokenCreated(**_token_out(t, st.store.clock()).model_dump(), token=token)


@router.delete("/tokens/{token_id}", status_code=204, summary="Revoke an API token",
               responses={404: {"model": Problem, "description": "no such token"}})
def revoke_token(token_id: TokenId, request: Request, p: Manager) -> Response:
    try:
        request.app.state.store.revoke_api_token_id(token_id, actor=p.username)
    except KeyError as exc:
        raise HTTPException(404, "no such token") from exc
    return Response(status_code=204)
