"""Typed FastAPI dependencies: the DB session, settings, and who is calling.

A caller is a :class:`Principal`: a user (Bearer JWT from ``/api/v1/auth/token``)
or an acquisition station (Bearer API key ``tsk_...``). Role checks are built on the
principal check; a check guarding patient data records refused attempts in the audit
log (anonymous, bad token and wrong role alike).

Usage in an endpoint::

    @router.get("/things/{patient_id}")
    def read(db: SessionDep, who: Annotated[Principal, Depends(allow(Role.clinician,
             audit_action="thing.read"))]): ...
"""
from __future__ import annotations

import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import timedelta
from typing import Annotated, Literal

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer, OAuth2PasswordBearer
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.core.config import Settings
from app.core.db import get_db
from app.core.errors import Forbidden, Unauthorized
from app.core.security import (
    InvalidToken,
    decode_access_token,
    hash_station_key,
    is_station_key,
)
from app.models import ActorType, Outcome, Role, Station, User

SessionDep = Annotated[Session, Depends(get_db, scope="function")]


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]

STATION = "station"
RoleName = Role | Literal["station"]

_oauth2 = OAuth2PasswordBearer(tokenUrl="/api/v1/auth/token", auto_error=False,
                               description="Users: access token from /api/v1/auth/token")
_station_bearer = HTTPBearer(auto_error=False, scheme_name="StationKey",
                             description="Acquisition stations: `Authorization: Bearer tsk_...`")


@dataclass(frozen=True)
class Principal:
    """Who is calling: a user or a station, with the site it belongs to."""

    actor_type: ActorType
    id: uuid.UUID
    site_id: uuid.UUID
    role: Role | None = None  # None for stations
    user: User | None = None
    station: Station | None = None

    @property
    def role_name(self) -> str:
        return self.role.value if self.role is not None else STATION

    def has_role(self, roles: Iterable[RoleName]) -> bool:
        names = {r.value if isinstance(r, Role) else r for r in roles}
        return self.role_name in names


def _bearer_token(request: Request) -> str | None:
    header = request.headers.get("authorization")
    if not header:
        return None
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise Unauthorized("the Authorization header must be 'Bearer <token>'")
    return token.strip()


def authenticate(db: Session, settings: Settings, token: str) -> Principal:
    """Resolve a bearer token to a principal, or raise :class:`Unauthorized`."""
    if is_station_key(token):
        station = db.scalar(select(Station).where(Station.key_hash == hash_station_key(token)))
        if station is None or not station.is_active:
            raise Unauthorized("unknown or revoked station key")
        return Principal(ActorType.station, station.id, station.site_id, station=station)
    try:
        claims = decode_access_token(token, secret=settings.secret_key.get_secret_value(),
                                     algorithm=settings.jwt_algorithm)
    except InvalidToken as exc:
        raise Unauthorized(str(exc)) from exc
    user = db.get(User, claims.user_id)
    if user is None or not user.is_active:
        raise Unauthorized("unknown or inactive user")
    return Principal(ActorType.user, user.id, user.site_id, role=user.role, user=user)


def get_principal(
    request: Request, db: SessionDep, settings: SettingsDep,
    _user_token: Annotated[str | None, Depends(_oauth2)] = None,
    _station_key: Annotated[HTTPAuthorizationCredentials | None, Depends(_station_bearer)] = None,
) -> Principal:
    """Any authenticated caller (401 otherwise)."""
    token = _bearer_token(request)
    if token is None:
        raise Unauthorized("credentials required")
    return authenticate(db, settings, token)


CurrentPrincipal = Annotated[Principal, Depends(get_principal)]


def _path_uuid(request: Request, name: str) -> uuid.UUID | None:
    value = request.path_params.get(name)
    if value is None:
        return None
    try:
        return uuid.UUID(str(value))
    except ValueError:
        return None


def allow(*roles: RoleName, audit_action: str | None = None):
    """A dependency admitting only ``roles`` (401 without valid credentials, 403 otherwise).

    With ``audit_action`` (routes touching patient data) a refusal is appended to the
    audit log, naming the ``patient_id`` / ``session_id`` path parameters if any.
    """
    if not roles:
        raise ValueError("allow() needs at least one role")

    def dependency(
        request: Request, db: SessionDep, settings: SettingsDep,
        _user_token: Annotated[str | None, Depends(_oauth2)] = None,
        _station_key: Annotated[HTTPAuthorizationCredentials | None,
                                Depends(_station_bearer)] = None,
    ) -> Principal:
        principal: Principal | None = None
        try:
            token = _bearer_token(request)
            if token is None:
                raise Unauthorized("credentials required")
            principal = authenticate(db, settings, token)
            if not principal.has_role(roles):
                raise Forbidden(f"role {principal.role_name!r} may not {audit_action or 'do this'}")
        except (Unauthorized, Forbidden) as exc:
            if audit_action is not None:
                from app.audit.service import record_event

                record_event(db, request, principal, audit_action, Outcome.denied,
                             patient_id=_path_uuid(request, "patient_id"),
                             session_id=_path_uuid(request, "session_id"), detail=str(exc))
            raise
        return principal

    dependency.__name__ = f"allow_{'_'.join(str(r) for r in roles)}"
    return dependency


AdminPrincipal = Annotated[Principal, Depends(allow(Role.admin))]


def token_lifetime(settings: Settings) -> timedelta:
    return timedelta(minutes=settings.access_token_minutes)
