"""API tokens and roles.

A token is 256 random bits (`secrets.token_urlsafe(32)`), shown once and stored only as
its SHA-256. A fast hash is enough here, unlike for passwords: slow, salted hashes exist
to make guessing low-entropy secrets expensive, and nobody can enumerate 2^256 tokens
whatever the hash costs. Looking a request's token up by its digest (unique index)
keeps the check O(1) and never compares the secret itself byte by byte.

Roles: `viewer` reads; `operator` also starts and cancels campaigns and stores
scenario/campaign definitions; `admin` also manages rigs, schedules, baselines and
tokens, and may act as an agent; `agent` reads and uses the `/agents/...` and run
lease/result routes (what a rig agent needs, nothing more).
"""

from __future__ import annotations

import hashlib
import secrets
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Annotated, Literal

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select
from sqlalchemy.orm import Session

from api.models import ApiToken

Role = Literal["viewer", "operator", "admin", "agent"]
ROLES: tuple[Role, ...] = ("viewer", "operator", "admin", "agent")

# required role -> roles that satisfy it
GRANTS: dict[Role, frozenset[str]] = {
    "viewer": frozenset(ROLES),
    "operator": frozenset({"operator", "admin"}),
    "admin": frozenset({"admin"}),
    "agent": frozenset({"agent", "admin"}),
}

TOKEN_PREFIX = "hil_"


def new_token() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def create_token(session: Session, *, name: str, role: Role) -> tuple[ApiToken, str]:
    """A new token row and the plain token (the only time it exists outside the client)."""
    if role not in ROLES:
        raise ValueError(f"role: {role!r} is not one of {list(ROLES)}")
    if session.scalar(select(ApiToken).where(ApiToken.name == name)) is not None:
        raise ValueError(f"name: a token named {name!r} already exists")
    token = new_token()
    row = ApiToken(name=name, role=role, token_hash=hash_token(token))
    session.add(row)
    session.flush()
    return row, token


def lookup(session: Session, token: str) -> ApiToken | None:
    row = session.scalar(select(ApiToken).where(ApiToken.token_hash == hash_token(token)))
    if row is None or row.revoked:
        return None
    return row


_bearer = HTTPBearer(auto_error=False, description="API token: `Authorization: Bearer hil_...`")


class Principal:
    def __init__(self, token_id: int, name: str, role: str) -> None:
        self.token_id = token_id
        self.name = name
        self.role = role


def require(role: Role) -> Callable[..., Principal]:
    """Dependency: 401 without a valid token, 403 when its role does not grant `role`."""
    allowed = GRANTS[role]

    def dependency(
        request: Request,
        creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ) -> Principal:
        if creds is None or creds.scheme.lower() != "bearer" or not creds.credentials:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "missing API token (Authorization: Bearer ...)",
                headers={"WWW-Authenticate": "Bearer"},
            )
        factory = request.app.state.sessions
        with factory() as session, session.begin():
            row = lookup(session, creds.credentials)
            if row is None:
                raise HTTPException(
                    status.HTTP_401_UNAUTHORIZED,
                    "invalid or revoked API token",
                    headers={"WWW-Authenticate": "Bearer"},
                )
            if row.role not in allowed:
                raise HTTPException(
                    status.HTTP_403_FORBIDDEN,
                    f"role {row.role!r} may not do this (needs {role!r})",
                )
            now = datetime.now(UTC)
            # Coarse on purpose: a write on every read would contend for SQLite's lock.
            if row.last_used_at is None or (now - row.last_used_at).total_seconds() > 60:
                row.last_used_at = now
            return Principal(row.id, row.name, row.role)

    dependency.required_role = role  # type: ignore[attr-defined]
    return dependency
