"""Typed FastAPI dependencies: the DB session, settings, and who is calling.

The caller is a :class:`~app.auth.principal.Principal` (a domain type): a user
(Bearer JWT from ``/api/v1/auth/token``, bound to a server-side session) or an
acquisition station (Bearer API key ``tsk_...``). This module only wires the
principal into FastAPI:

- :func:`allow` admits the given roles (401 without valid credentials, 403 otherwise);
- :func:`audited` does the same for a route with an audited action and hands the route
  an :class:`~app.audit.service.AuditedAccess` bound to that one action name: a
  refusal is recorded by the dependency, the route records ``allowed`` or
  ``not_found`` through it.

Usage in an endpoint::

    Reader = Annotated[AuditedAccess, audited("thing.read", Role.clinician)]

    @router.get("/things/{patient_id}")
    def read(patient_id: uuid.UUID, access: Reader):
        thing = find(access.db, access.principal, patient_id)
        if thing is None:
            raise access.not_found(f"no thing {patient_id}", patient_id=patient_id)
        access.allowed(patient_id=patient_id)
"""
from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer, OAuth2PasswordBearer
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.audit.service import AuditedAccess, record_event
from app.auth.principal import STATION, Principal, RoleName
from app.auth.sessions import principal_of_token, token_lifetime
from app.core.config import Settings
from app.core.db import get_db
from app.core.errors import AppError, Forbidden, Unauthorized
from app.core.security import hash_station_key, is_station_key
from app.models import Outcome, Role, Station

__all__ = [
    "STATION", "AdminPrincipal", "CurrentPrincipal", "OwnerPrincipal", "Principal",
    "SessionDep", "SettingsDep", "allow", "audited", "authenticate", "token_lifetime",
]

SessionDep = Annotated[Session, Depends(get_db, scope="function")]

#: Where :func:`allow` leaves the admitted principal on ``request.state`` (for the
#: refusals :mod:`app.api.refusals` records after the route).
ADMITTED_PRINCIPAL = "audit_principal"
#: The attribute naming an audited dependency's action (read by :mod:`app.api.refusals`).
AUDIT_ACTION = "audit_action"


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]

_oauth2 = OAuth2PasswordBearer(tokenUrl="/api/v1/auth/token", auto_error=False,
                               description="Users: access token from /api/v1/auth/token")
_station_bearer = HTTPBearer(auto_error=False, scheme_name="StationKey",
                             description="Acquisition stations: `Authorization: Bearer tsk_...`")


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
        return Principal.of_station(station)
    return principal_of_token(db, token, settings)


def _principal(request: Request, db: Session, settings: Settings) -> Principal:
    token = _bearer_token(request)
    if token is None:
        raise Unauthorized("credentials required")
    return authenticate(db, settings, token)


def bearer_principal(request: Request, db: Session) -> Principal | None:
    """Whoever the request's bearer token names, or ``None`` (no or an invalid token)."""
    try:
        return _principal(request, db, request.app.state.settings)
    except AppError:
        return None


def get_principal(
    request: Request, db: SessionDep, settings: SettingsDep,
    _user_token: Annotated[str | None, Depends(_oauth2)] = None,
    _station_key: Annotated[HTTPAuthorizationCredentials | None, Depends(_station_bearer)] = None,
) -> Principal:
    """Any authenticated caller (401 otherwise)."""
    return _principal(request, db, settings)


CurrentPrincipal = Annotated[Principal, Depends(get_principal)]


def _path_uuid(request: Request, name: str) -> uuid.UUID | None:
    value = request.path_params.get(name)
    if value is None:
        return None
    try:
        return uuid.UUID(str(value))
    except ValueError:
        return None


def _admitted(request: Request, db: Session, settings: Settings, roles: tuple[RoleName, ...],
              audit_action: str | None) -> Principal:
    principal: Principal | None = None
    try:
        principal = _principal(request, db, settings)
        if not principal.has_role(roles):
            raise Forbidden(f"role {principal.role_name!r} may not {audit_action or 'do this'}")
    except (Unauthorized, Forbidden) as exc:
        if audit_action is not None:
            record_event(db, request, principal, audit_action, Outcome.denied,
                         patient_id=_path_uuid(request, "patient_id"),
                         session_id=_path_uuid(request, "session_id"), detail=str(exc))
        raise
    if audit_action is not None:
        setattr(request.state, ADMITTED_PRINCIPAL, principal)
    return principal


def allow(*roles: RoleName, audit_action: str | None = None) -> Callable[..., Principal]:
    """A dependency admitting only ``roles`` (401 without valid credentials, 403 otherwise).

    With ``audit_action`` a refusal is appended to the audit log, naming the
    ``patient_id`` / ``session_id`` path parameters if any. Routes that also record
    what they serve use :func:`audited` instead.
    """
    if not roles:
        raise ValueError("allow() needs at least one role")

    def dependency(
        request: Request, db: SessionDep, settings: SettingsDep,
        _user_token: Annotated[str | None, Depends(_oauth2)] = None,
        _station_key: Annotated[HTTPAuthorizationCredentials | None,
                                Depends(_station_bearer)] = None,
    ) -> Principal:
        return _admitted(request, db, settings, roles, audit_action)

    dependency.__name__ = f"allow_{'_'.join(str(r) for r in roles)}"
    setattr(dependency, AUDIT_ACTION, audit_action)
    return dependency


def _audited(action: str, roles: tuple[RoleName, ...]) -> Callable[..., Iterator[AuditedAccess]]:
    admitted = allow(*roles, audit_action=action)

    # Depends() as the default, not in the annotation: with postponed annotations a
    # closure variable inside Annotated[...] could not be resolved.
    def dependency(request: Request, db: SessionDep,
                   principal: Principal = Depends(admitted)) -> Iterator[AuditedAccess]:  # noqa: B008
        access = AuditedAccess(db, request, principal, action)
        try:
            yield access
        except AppError as exc:
            access.refused(exc)
            raise

    dependency.__name__ = f"audited_{action.replace('.', '_')}"
    setattr(dependency, AUDIT_ACTION, action)
    return dependency


def audited(action: str, *roles: RoleName) -> Any:
    """``Depends()`` admitting ``roles`` for the audited ``action``.

    Refusals by role or credentials are recorded here; the route records ``allowed``
    / ``not_found`` through the :class:`AuditedAccess` it receives, and any other
    refusal it raises is recorded on the way out (one action name per route, one
    event per request). Use as ``Annotated[AuditedAccess, audited("x.read", ...)]``.
    """
    return Depends(_audited(action, roles), scope="function")


AdminPrincipal = Annotated[Principal, Depends(allow(Role.owner, Role.admin))]
OwnerPrincipal = Annotated[Principal, Depends(allow(Role.owner))]
