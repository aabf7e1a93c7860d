"""``POST /api/v1/auth/token`` (OAuth2 password flow) and ``GET /api/v1/auth/me``."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends
from fastapi.security import OAuth2PasswordRequestForm

from app.api.deps import CurrentPrincipal, SessionDep, SettingsDep, token_lifetime
from app.auth import service
from app.auth.schemas import Me, Token
from app.core.errors import PROBLEM_RESPONSES, Unauthorized
from app.core.security import create_access_token

router = APIRouter(prefix="/auth", tags=["auth"], responses=PROBLEM_RESPONSES)


@router.post("/token", response_model=Token)
def login(db: SessionDep, settings: SettingsDep,
          form: Annotated[OAuth2PasswordRequestForm, Depends()]) -> Token:
    """Exchange e-mail (``username``) and password for an access token (≤ 30 minutes)."""
    user = service.authenticate(db, form.username, form.password)
    if user is None:
        raise Unauthorized("incorrect e-mail or password")
    lifetime = token_lifetime(settings)
    token = create_access_token(user.id, secret=settings.secret_key.get_secret_value(),
                                lifetime=lifetime, algorithm=settings.jwt_algorithm)
    return Token(access_token=token, expires_in=int(lifetime.total_seconds()))


@router.get("/me", response_model=Me)
def me(principal: CurrentPrincipal) -> Me:
    """Who the credentials belong to (users and stations)."""
    if principal.user is not None:
        user = principal.user
        return Me(actor_type="user", id=user.id, role=principal.role_name, site_id=user.site_id,
                  site_name=user.site.name, name=user.email)
    station = principal.station
    assert station is not None
    return Me(actor_type="station", id=station.id, role=principal.role_name,
              site_id=station.site_id, site_name=station.site.name, name=station.station_id)
