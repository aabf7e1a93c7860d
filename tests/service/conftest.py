"""Service test fixtures: real databases built by ``alembic upgrade head``, real Redis.

Every test that uses ``database_url`` (directly or through ``app``/``client``/``db``)
runs twice: on SQLite (a temporary file) and on PostgreSQL (a throwaway database
created on ``TREMOR_TEST_DATABASE_URL``'s server for this test session and dropped at
its end; default ``postgresql+psycopg://postgres@127.0.0.1:5432/postgres``). Without a
reachable server the PostgreSQL half skips, or fails under ``TREMOR_REQUIRE_SERVICES=1``.

Isolation: a test that uses the shared ``app`` (``client``, ``db``, ``actors``) runs
inside one transaction on one connection, rolled back at its end: the app's sessions
and the test's are bound to that connection and each of their commits releases a
SAVEPOINT (SQLAlchemy's "join a session into an external transaction"), so the
application's commit, rollback and after-commit hooks run as in production while no
row outlives the test. A test whose rows must be committed for real (another engine or
process on the same database, concurrent requests on several connections) asks for
``clean_db`` or is marked ``@pytest.mark.commits``: every table is emptied before and
after it, and its commits are real. So do the tests on SQLite (:func:`commits_for_real`).

Principals: the ``actors`` fixture creates two sites and one principal of each kind
and gives ``actors.headers(name)`` for ``ACTOR_NAMES``.
"""
from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import Engine, create_engine, make_url, text
from sqlalchemy.engine import URL
from sqlalchemy.orm import Session, sessionmaker

from app.auth.sessions import issue_token
from app.core.config import Settings
from app.core.db import session_scope
from app.core.migrate import upgrade_head
from app.core.security import hash_password, hash_station_key
from app.main import create_app
from app.models import Base, Patient, RecordingSession, Role, SessionStatus, Site, Station, User
from tests.conftest import XDIST_WORKER, require_service, worker_number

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


def _psycopg_url(raw: str) -> URL:
    url = make_url(raw)
    if url.drivername in ("postgresql", "postgres"):
        url = url.set(drivername="postgresql+psycopg")
    return url


@pytest.fixture(scope="session")
def postgres_server_url() -> URL:
    """The PostgreSQL server to create throwaway databases on (skip/fail when unreachable)."""
    raw = os.environ.get("TREMOR_TEST_DATABASE_URL", DEFAULT_PG_URL)
    url = _psycopg_url(raw)
    engine = create_engine(url, connect_args={"connect_timeout": 3})
    try:
        with engine.connect() as connection:
            connection.execute(text("SELECT 1"))
    except Exception as exc:  # noqa: BLE001 - any failure means "not available"
        require_service("PostgreSQL", f"{url.render_as_string(hide_password=True)}: {exc}")
    finally:
        engine.dispose()
    return url


@pytest.fixture(scope="session")
def throwaway_postgres(postgres_server_url: URL):
    """A factory of empty PostgreSQL databases, each dropped at the end of the session."""
    admin = create_engine(postgres_server_url, isolation_level="AUTOCOMMIT")
    created: list[str] = []

    def make() -> str:
        # the xdist worker in the name: which process left a database behind, if one did
        name = f"tremor_test_{XDIST_WORKER or 'main'}_{uuid.uuid4().hex[:12]}"
        with admin.connect() as connection:
            connection.execute(text(f'CREATE DATABASE "{name}"'))
        created.append(name)
        return postgres_server_url.set(database=name).render_as_string(hide_password=False)

    yield make
    with admin.connect() as connection:
        for name in created:
            connection.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    admin.dispose()


@pytest.fixture(scope="session", params=["sqlite", pytest.param("postgresql",
                                                                  marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> str:
    """A migrated (``alembic upgrade head``) database on each backend."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('sqlite') / 'tremor.db'}"
    else:
        url = request.getfixturevalue("throwaway_postgres")()
    upgrade_head(url)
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


@pytest.fixture(scope="session")
def broker_url() -> str:
    """A reachable Redis (skip/fail when unreachable), a database index of its own per
    xdist worker (:func:`broker_url_of_worker`)."""
    import redis

    url = broker_url_of_worker(os.environ.get("TREMOR_TEST_BROKER_URL", DEFAULT_BROKER_URL),
                               worker_number())
    try:
        client = redis.Redis.from_url(url, socket_connect_timeout=2, socket_timeout=2)
        client.ping()
        client.close()
    except Exception as exc:  # noqa: BLE001
        require_service("Redis", f"{url}: {exc}")
    return url


def make_test_settings(database_url: str, data_dir: Path, **overrides) -> Settings:
    values = {"env": "test", "database_url": database_url, "secret_key": TEST_SECRET,
              "research_key": TEST_RESEARCH_KEY, "data_dir": data_dir, "broker_url": None,
              **overrides}
    return Settings(**values)


@pytest.fixture(scope="session")
def settings(database_url: str, tmp_path_factory: pytest.TempPathFactory) -> Settings:
    return make_test_settings(database_url, tmp_path_factory.mktemp("data"))


@pytest.fixture(scope="session")
def app(settings: Settings) -> FastAPI:
    return create_app(settings)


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


@pytest.fixture
def clean_db(app: FastAPI) -> Iterator[Engine]:
    """Empty tables and real commits (the module's docstring); emptied again afterwards,
    so that the rolled-back tests after it start from empty tables too."""
    engine: Engine = app.state.engine
    delete_all_rows(engine)
    yield engine
    delete_all_rows(engine)


def commits_for_real(request: pytest.FixtureRequest, engine: Engine) -> bool:
    """Whether this test needs real commits: it asks for ``clean_db`` (directly or through
    a fixture such as ``ingest_app``), is marked ``commits``, or runs on SQLite, where
    the outer transaction would hold the database's write lock (``BEGIN IMMEDIATE``,
    :func:`app.core.db.make_engine`) against the app's other connections."""
    return ("clean_db" in request.fixturenames
            or request.node.get_closest_marker("commits") is not None
            or engine.dialect.name == "sqlite")


@pytest.fixture
def isolated_db(request: pytest.FixtureRequest, app: FastAPI) -> Iterator[None]:
    """The shared app's database for one test: a rolled-back outer transaction, or empty
    tables and real commits for the tests that need them (the module's docstring)."""
    engine: Engine = app.state.engine
    if commits_for_real(request, engine):
        request.getfixturevalue("clean_db")
        yield
        return
    shared = app.state.sessionmaker
    with engine.connect() as connection:
        outer = connection.begin()
        app.state.sessionmaker = sessionmaker(
            bind=connection, expire_on_commit=shared.kw["expire_on_commit"],
            autoflush=shared.kw["autoflush"], join_transaction_mode="create_savepoint")
        try:
            yield
        finally:
            app.state.sessionmaker = shared
            if outer.is_active:
                outer.rollback()


@pytest.fixture
def db(app: FastAPI, isolated_db: None) -> Iterator[Session]:
    """A session for arranging and checking rows; commit explicitly to make them visible."""
    session = app.state.sessionmaker()
    try:
        yield session
    finally:
        session.rollback()
        session.close()


@pytest.fixture(scope="session")
def _running_client(app: FastAPI) -> Iterator[TestClient]:
    """One started app (lifespan entered once) per backend."""
    with TestClient(app) as test_client:
        yield test_client


@pytest.fixture
def client(_running_client: TestClient, isolated_db: None) -> TestClient:
    """An HTTP client on the app, over empty tables (``isolated_db``)."""
    _running_client.cookies.clear()
    return _running_client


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


@pytest.fixture
def actors(app: FastAPI, isolated_db: None, settings: Settings) -> Actors:
    with session_scope(app.state.sessionmaker) as session:
        site_a, site_b = Site(name="Site A"), Site(name="Site B")
        users = {
            "admin": _user("admin@a.example", Role.admin, site_a),
            "clinician": _user("clinician@a.example", Role.clinician, site_a),
            "clinician_other_site": _user("clinician@b.example", Role.clinician, site_b),
            "researcher": _user("researcher@b.example", Role.researcher, site_b),
            "owner": _user("owner@a.example", Role.owner, site_a),
            "admin_other_site": _user("admin@b.example", Role.admin, site_b),
        }
        station, key = _station("station-a-1", site_a)
        other_station, other_key = _station("station-b-1", site_b)
        session.add_all([site_a, site_b, *users.values(), station, other_station])
    return Actors(settings, app.state.sessionmaker, site_a, site_b, users, station, key,
                  other_station, other_key)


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


@pytest.fixture
def patient_data(app: FastAPI, actors: Actors) -> PatientData:
    with session_scope(app.state.sessionmaker) as session:
        patient_a = add_patient(session, actors.site_a, "MRN-A-0001")
        session_a = add_session(session, patient_a, actors.station,
                                acquired_at=datetime(2026, 12, 1, 10, 30, tzinfo=UTC))
        patient_b = add_patient(session, actors.site_b, "MRN-B-0001")
        session_b = add_session(session, patient_b, actors.other_station,
                                acquired_at=datetime(2026, 12, 2, 23, 45, tzinfo=UTC))
    return PatientData(patient_a, session_a, patient_b, session_b)


# --------------------------------------------------------------------------- ingest
@pytest.fixture
def ingest_app(database_url: str, clean_db, tmp_path: Path) -> Iterator[FastAPI]:
    """The whole API on the test database with its own data folder (ingest tests)."""
    from tests.service.ingest_helpers import make_ingest_app

    app = make_ingest_app(database_url, tmp_path / "data")
    yield app
    app.state.engine.dispose()


@pytest.fixture
def ingest_client(ingest_app: FastAPI) -> Iterator[TestClient]:
    with TestClient(ingest_app) as client:
        yield client
