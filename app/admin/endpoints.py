"""``/api/v1/admin/{sites,users,stations}``: admins only."""
from __future__ import annotations

import uuid

from fastapi import APIRouter, status

from app.admin import schemas, service
from app.api.deps import AdminPrincipal, SessionDep
from app.core.errors import PROBLEM_RESPONSES
from app.models import Role, Site, Station, User
from sqlalchemy import select

router = APIRouter(prefix="/admin", tags=["admin"], responses=PROBLEM_RESPONSES)


# --- sites -----------------------------------------------------------------------------
@router.get("/sites", response_model=list[schemas.SiteOut])
def list_sites(db: SessionDep, _: AdminPrincipal) -> list[Site]:
    return list(db.scalars(select(Site).order_by(Site.name)))


@router.post("/sites", response_model=schemas.SiteOut, status_code=status.HTTP_201_CREATED)
def create_site(body: schemas.SiteCreate, db: SessionDep, _: AdminPrincipal) -> Site:
    return service.create_site(db, body.name)


@router.get("/sites/{id}", response_model=schemas.SiteOut)
def read_site(id: uuid.UUID, db: SessionDep, _: AdminPrincipal) -> Site:
    return service.get_site(db, id)


@router.patch("/sites/{id}", response_model=schemas.SiteOut)
def update_site(id: uuid.UUID, body: schemas.SiteUpdate, db: SessionDep,
                _: AdminPrincipal) -> Site:
    site = service.get_site(db, id)
    return service.rename_site(db, site, body.name) if body.name else site


@router.delete("/sites/{id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_site(id: uuid.UUID, db: SessionDep, _: AdminPrincipal) -> None:
    service.delete_site(db, service.get_site(db, id))


# --- users -----------------------------------------------------------------------------
@router.get("/users", response_model=list[schemas.UserOut])
def list_users(db: SessionDep, _: AdminPrincipal, site_id: uuid.UUID | None = None,
               role: Role | None = None) -> list[User]:
    statement = select(User).order_by(User.email)
    if site_id is not None:
        statement = statement.where(User.site_id == site_id)
    if role is not None:
        statement = statement.where(User.role == role)
    return list(db.scalars(statement))


@router.post("/users", response_model=schemas.UserOut, status_code=status.HTTP_201_CREATED)
def create_user(body: schemas.UserCreate, db: SessionDep, _: AdminPrincipal) -> User:
    return service.create_user(db, email=str(body.email), password=body.password, role=body.role,
                               site_id=body.site_id, full_name=body.full_name)


@router.get("/users/{id}", response_model=schemas.UserOut)
def read_user(id: uuid.UUID, db: SessionDep, _: AdminPrincipal) -> User:
    return service.get_user(db, id)


@router.patch("/users/{id}", response_model=schemas.UserOut)
def update_user(id: uuid.UUID, body: schemas.UserUpdate, db: SessionDep,
                admin: AdminPrincipal) -> User:
    return service.update_user(db, service.get_user(db, id), acting_user_id=admin.id,
                               **body.model_dump(exclude_unset=True))


@router.delete("/users/{id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_user(id: uuid.UUID, db: SessionDep, admin: AdminPrincipal) -> None:
    service.delete_user(db, service.get_user(db, id), acting_user_id=admin.id)


# --- stations --------------------------------------------------------------------------
@router.get("/stations", response_model=list[schemas.StationOut])
def list_stations(db: SessionDep, _: AdminPrincipal,
                  site_id: uuid.UUID | None = None) -> list[Station]:
    statement = select(Station).order_by(Station.station_id)
    if site_id is not None:
        statement = statement.where(Station.site_id == site_id)
    return list(db.scalars(statement))


@router.post("/stations", response_model=schemas.StationWithKey,
             status_code=status.HTTP_201_CREATED)
def create_station(body: schemas.StationCreate, db: SessionDep,
                   _: AdminPrincipal) -> schemas.StationWithKey:
    """Register an acquisition PC; the response holds its API key, shown only this once."""
    station, key = service.create_station(db, name=body.name, site_id=body.site_id,
                                          station_id=body.station_id)
    return schemas.StationWithKey(**schemas.StationOut.model_validate(station).model_dump(),
                                  api_key=key)


@router.get("/stations/{id}", response_model=schemas.StationOut)
def read_station(id: uuid.UUID, db: SessionDep, _: AdminPrincipal) -> Station:
    return service.get_station(db, id)


@router.patch("/stations/{id}", response_model=schemas.StationOut)
def update_station(id: uuid.UUID, body: schemas.StationUpdate, db: SessionDep,
                   _: AdminPrincipal) -> Station:
    return service.update_station(db, service.get_station(db, id),
                                  **body.model_dump(exclude_unset=True))


@router.post("/stations/{id}/key", response_model=schemas.StationWithKey)
def rotate_station_key(id: uuid.UUID, db: SessionDep,
                       _: AdminPrincipal) -> schemas.StationWithKey:
    """Replace the station's API key (the old one stops working); the new key is shown once."""
    station = service.get_station(db, id)
    key = service.rotate_station_key(db, station)
    return schemas.StationWithKey(**schemas.StationOut.model_validate(station).model_dump(),
                                  api_key=key)


@router.delete("/stations/{id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_station(id: uuid.UUID, db: SessionDep, _: AdminPrincipal) -> None:
    service.delete_station(db, service.get_station(db, id))
