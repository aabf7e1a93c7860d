"""What the service tests arrange rows with: the test secrets and password, the test
settings, the principals of :class:`Actors`, patients and sessions, and the two ways a
test's database is left clean (emptied, or a rolled-back outer transaction; the fixtures
in :mod:`tests.service.fixtures`).
"""
from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlsplit, urlunsplit

from sqlalchemy import Engine, make_url
from sqlalchemy.engine import URL
from sqlalchemy.orm import Session, sessionmaker

from app.auth.sessions import issue_token
from app.core.config import Settings
from app.core.db import session_scope
from app.core.security import hash_password, hash_station_key
from app.models import Base, Patient, RecordingSession, Role, SessionStatus, Site, Station, User

if TYPE_CHECKING:  # pragma: no cover
    import pytest
    from fastapi import FastAPI

DEFAULT_PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
DEFAULT_BROKER_URL = "redis://127.0.0.1:6379/14"
#: Redis's default ``databases 16``: indexes 0-15.
REDIS_LAST_DB_INDEX = 15
TEST_SECRET = "test-secret-" + "x" * 40
TEST_RESEARCH_KEY = "test-research-key-" + "r" * 40
TEST_PASSWORD = "correct horse battery staple"
#: Hashed once: Argon2 is deliberately slow and the fixtures create users per test.
TEST_PASSWORD_HASH = hash_password(TEST_PASSWORD)

#: Every kind of caller the role matrix covers.
ACTOR_NAMES = ("admin", "clinician", "clinician_other_site", "researcher", "station",
               "none", "expired")


def psycopg_url(raw: str) -> URL:
    """``raw`` with the psycopg (3) driver where it names PostgreSQL without one."""
    url = make_url(raw)
    if url.drivername in ("postgresql", "postgres"):
        url = url.set(drivername="postgresql+psycopg")
    return url


def broker_url_of_worker(base_url: str, number: int) -> str:
    """``base_url`` with the Redis database index moved up by the xdist worker's number:
    ``redis://h:6379/9`` is worker 0's, ``redis://h:6379/10`` worker 1's."""
    parts = urlsplit(base_url)
    base_index = int(parts.path.strip("/") or 0)
    index = base_index + number
    if index > REDIS_LAST_DB_INDEX:
        raise ValueError(f"{base_url}: worker {number} would use Redis db {index}; "
                         f"start TREMOR_TEST_BROKER_URL at most at {REDIS_LAST_DB_INDEX - number}")
    return urlunsplit(parts._replace(path=f"/{index}"))


def make_test_settings(database_url: str, data_dir: Path, **overrides) -> Settings:
    values = {"env": "test", "database_url": database_url, "secret_key": TEST_SECRET,
              "research_key": TEST_RESEARCH_KEY, "data_dir": data_dir, "broker_url": None,
              **overrides}
    return Settings(**values)


def delete_all_rows(engine: Engine) -> None:
    """Empty every table of the models (children first).

    DELETE, not TRUNCATE: on a handful of rows PostgreSQL's TRUNCATE costs ~100 ms a table.
    The audit table's append-only triggers are suspended for this transaction only (the
    test database's owner may; :mod:`app.audit.append_only`).
    """
    from app.audit.append_only import suspended

    with engine.begin() as connection, suspended(connection):
        for table in reversed(Base.metadata.sorted_tables):
            connection.execute(table.delete())


def commits_for_real(request: pytest.FixtureRequest, engine: Engine) -> bool:
    """Whether this test needs real commits: it asks for ``clean_db`` (directly or through
    a fixture such as ``ingest_app``), is marked ``commits``, or runs on SQLite, where
    the outer transaction would hold the database's write lock (``BEGIN IMMEDIATE``,
    :func:`app.core.db.make_engine`) against the app's other connections."""
    return ("clean_db" in request.fixturenames
            or request.node.get_closest_marker("commits") is not None
            or engine.dialect.name == "sqlite")


@dataclass
class Actors:
    """Two sites and one principal of each kind (see :data:`ACTOR_NAMES`)."""

    settings: Settings
    sessionmaker: sessionmaker[Session]
    site_a: Site
    site_b: Site
    users: dict[str, User]
    station: Station
    station_key: str
    other_station: Station
    other_station_key: str
    _tokens: dict[str, str] = field(default_factory=dict)

    def token(self, name: str, *, now: datetime | None = None,
              lifetime: timedelta = timedelta(minutes=5)) -> str:
        """A token of user ``name`` with its server-side session (as a sign-in makes)."""
        with session_scope(self.sessionmaker) as db:
            token, _ = issue_token(db, self.users[name].id, self.settings, now=now,
                                   lifetime=lifetime)
        return token

    def headers(self, name: str) -> dict[str, str]:
        if name == "none":
            return {}
        if name == "station":
            return {"Authorization": f"Bearer {self.station_key}"}
        if name == "other_station":
            return {"Authorization": f"Bearer {self.other_station_key}"}
        if name == "expired":
            issued = datetime.now(UTC) - timedelta(hours=2)
            token = self.token("clinician", now=issued, lifetime=timedelta(minutes=30))
            return {"Authorization": f"Bearer {token}"}
        if name not in self._tokens:
            self._tokens[name] = self.token(name)
        return {"Authorization": f"Bearer {self._tokens[name]}"}

    def actor_id(self, name: str) -> uuid.UUID | None:
        if name == "station":
            return self.station.id
        return self.users[name].id if name in self.users else None


def _user(email: str, role: Role, site: Site) -> User:
    return User(email=email, password_hash=TEST_PASSWORD_HASH, role=role, site=site)


def _station(name: str, site: Site) -> tuple[Station, str]:
    key = f"tsk_test-{name}-{uuid.uuid4().hex}"
    return Station(name=name, station_id=name, site=site, key_hash=hash_station_key(key),
                   key_prefix=key[:12]), key


@dataclass(frozen=True)
class Spares:
    """Objects the admin routes may change or delete: an empty site, a clinician and a
    station of site A."""

    empty_site: uuid.UUID
    spare_user: uuid.UUID
    spare_station: uuid.UUID


def add_spares(app: FastAPI, actors: Actors) -> Spares:
    with session_scope(app.state.sessionmaker) as session:
        empty_site = Site(name="Empty site")
        spare_user = User(email="spare@a.example", password_hash=TEST_PASSWORD_HASH,
                          role=Role.clinician, site_id=actors.site_a.id)
        spare_station = Station(name="spare", station_id="spare", site_id=actors.site_a.id,
                                key_hash=hash_station_key(f"tsk_spare{uuid.uuid4()}"),
                                key_prefix="tsk_spare")
        session.add_all([empty_site, spare_user, spare_station])
    return Spares(empty_site.id, spare_user.id, spare_station.id)


def add_patient(session: Session, site: Site | uuid.UUID, external_id: str,
                pseudonym: str | None = None) -> Patient:
    site_id = site.id if isinstance(site, Site) else site
    patient = Patient(site_id=site_id, external_id=external_id,
                      pseudonym=pseudonym or f"P-{uuid.uuid4().hex[:10].upper()}")
    session.add(patient)
    session.flush()
    return patient


def add_session(session: Session, patient: Patient, station: Station, *,
                acquired_at: datetime | None = None,
                status: SessionStatus = SessionStatus.queued) -> RecordingSession:
    row = RecordingSession(
        patient_id=patient.id, station_id=station.id,
        acquired_at=acquired_at or datetime(2026, 12, 1, 10, 30, tzinfo=UTC),
        limb="right_forearm", pose="outstretched", clothing="t-shirt",
        bundle_sha256=uuid.uuid4().hex + uuid.uuid4().hex, bundle_size_bytes=1234, status=status,
    )
    session.add(row)
    session.flush()
    return row


@dataclass
class PatientData:
    """A patient with one session on each site (A: the clinician's, B: the other one)."""

    patient_a: Patient
    session_a: RecordingSession
    patient_b: Patient
    session_b: RecordingSession
