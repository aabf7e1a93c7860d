"""Create and change sites, users and stations. Flushes, never commits.

Used by the admin endpoints and by the CLI (``tremor user add``, ``tremor station add``).
"""
from __future__ import annotations

import uuid

from sqlalchemy import exists, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.auth.service import normalise_email
from app.core.errors import Conflict, NotFound, UnprocessableContent
from app.core.security import hash_password, hash_station_key, new_station_key
from app.models import Patient, RecordingSession, Role, Site, Station, User


def _flush(db: Session, what: str) -> None:
    try:
        with db.begin_nested():
            db.flush()
    except IntegrityError as exc:
        raise Conflict(f"{what} already exists") from exc


def get_site(db: Session, site_id: uuid.UUID) -> Site:
    site = db.get(Site, site_id)
    if site is None:
        raise NotFound(f"no site {site_id}")
    return site


def site_by_name(db: Session, name: str) -> Site | None:
    return db.scalar(select(Site).where(Site.name == name))


def create_site(db: Session, name: str) -> Site:
    site = Site(name=name)
    db.add(site)
    _flush(db, f"site {name!r}")
    return site


def rename_site(db: Session, site: Site, name: str) -> Site:
    site.name = name
    _flush(db, f"site {name!r}")
    return site


def delete_site(db: Session, site: Site) -> None:
    for model, label in ((User, "users"), (Station, "stations"), (Patient, "patients")):
        if db.scalar(select(exists().where(model.site_id == site.id))):
            raise Conflict(f"site {site.name!r} still has {label}")
    db.delete(site)
    db.flush()


def create_user(db: Session, *, email: str, password: str, role: Role, site_id: uuid.UUID,
                full_name: str | None = None) -> User:
    get_site(db, site_id)
    email = normalise_email(email)
    if db.scalar(select(exists().where(User.email == email))):
        raise Conflict(f"user {email!r} already exists")
    user = User(email=email, password_hash=hash_password(password), role=role,
                site_id=site_id, full_name=full_name)
    db.add(user)
    _flush(db, f"user {email!r}")
    return user


def get_user(db: Session, user_id: uuid.UUID) -> User:
    user = db.get(User, user_id)
    if user is None:
        raise NotFound(f"no user {user_id}")
    return user


def update_user(db: Session, user: User, *, acting_user_id: uuid.UUID, password: str | None = None,
                role: Role | None = None, site_id: uuid.UUID | None = None,
                full_name: str | None = None, is_active: bool | None = None) -> User:
    if user.id == acting_user_id and (is_active is False or (role is not None and role != user.role)):
        raise UnprocessableContent("an admin cannot deactivate or demote themself")
    if password is not None:
        user.password_hash = hash_password(password)
    if role is not None:
        user.role = role
    if site_id is not None:
        get_site(db, site_id)
        user.site_id = site_id
    if full_name is not None:
        user.full_name = full_name
    if is_active is not None:
        user.is_active = is_active
    db.flush()
    return user


def delete_user(db: Session, user: User, *, acting_user_id: uuid.UUID) -> None:
    if user.id == acting_user_id:
        raise UnprocessableContent("an admin cannot delete themself")
    db.delete(user)
    db.flush()


def create_station(db: Session, *, name: str, site_id: uuid.UUID,
                   station_id: str | None = None) -> tuple[Station, str]:
    """A new station and its API key (returned once; only the hash is stored)."""
    get_site(db, site_id)
    station_id = station_id or name
    if db.scalar(select(exists().where(Station.station_id == station_id))):
        raise Conflict(f"station_id {station_id!r} already exists")
    key = new_station_key()
    station = Station(name=name, site_id=site_id, station_id=station_id,
                      key_hash=hash_station_key(key), key_prefix=key[:12])
    db.add(station)
    _flush(db, f"station {name!r} in this site")
    return station, key


def get_station(db: Session, station_uuid: uuid.UUID) -> Station:
    station = db.get(Station, station_uuid)
    if station is None:
        raise NotFound(f"no station {station_uuid}")
    return station


def rotate_station_key(db: Session, station: Station) -> str:
    key = new_station_key()
    station.key_hash = hash_station_key(key)
    station.key_prefix = key[:12]
    db.flush()
    return key


def update_station(db: Session, station: Station, *, name: str | None = None,
                   is_active: bool | None = None) -> Station:
    if name is not None:
        station.name = name
    if is_active is not None:
        station.is_active = is_active
    _flush(db, f"station {name!r} in this site")
    return station


def delete_station(db: Session, station: Station) -> None:
    if db.scalar(select(exists().where(RecordingSession.station_id == station.id))):
        raise Conflict(f"station {station.name!r} has uploaded sessions; deactivate it instead")
    db.delete(station)
    db.flush()
