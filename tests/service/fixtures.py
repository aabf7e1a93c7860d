"""Service test fixtures: real databases built by ``alembic upgrade head``, real Redis.

Registered for the whole suite by the root ``tests/conftest.py`` (``pytest_plugins``);
every import of the service (SQLAlchemy, FastAPI, the app) is made inside the fixture
that needs it, so a run that uses none of them (the analysis tests) does not pay for
them. The helpers tests arrange rows with are in :mod:`tests.service.support`.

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
after it, and its commits are real. So do the tests on SQLite
(:func:`tests.service.support.commits_for_real`).

Principals: the ``actors`` fixture creates two sites and one principal of each kind
and gives ``actors.headers(name)`` for ``ACTOR_NAMES``.
"""
from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.conftest import XDIST_WORKER, require_service, worker_number

if TYPE_CHECKING:  # pragma: no cover
    from fastapi import FastAPI
    from fastapi.testclient import TestClient
    from sqlalchemy import Engine
    from sqlalchemy.engine import URL
    from sqlalchemy.orm import Session

    from app.core.config import Settings
    from tests.service.support import Actors, PatientData


@pytest.fixture(scope="session")
def postgres_server_url() -> URL:
    """The PostgreSQL server to create throwaway databases on (skip/fail when unreachable)."""
    from sqlalchemy import create_engine, text

    from tests.service.support import DEFAULT_PG_URL, psycopg_url

    url = psycopg_url(os.environ.get("TREMOR_TEST_DATABASE_URL", DEFAULT_PG_URL))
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
    from sqlalchemy import create_engine, text

    admin = create_engine(postgres_server_url, isolation_level="AUTOCOMMIT")
    created: list[str] = []

    def make(template: str | None = None) -> str:
        # the xdist worker in the name: which process left a database behind, if one did
        name = f"tremor_test_{XDIST_WORKER or 'main'}_{uuid.uuid4().hex[:12]}"
        copy_of = f' TEMPLATE "{template}"' if template else ""
        with admin.connect() as connection:
            connection.execute(text(f'CREATE DATABASE "{name}"{copy_of}'))
        created.append(name)
        return postgres_server_url.set(database=name).render_as_string(hide_password=False)

    yield make
    with admin.connect() as connection:
        for name in created:
            connection.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    admin.dispose()


@pytest.fixture(scope="session")
def migrated_postgres(throwaway_postgres):
    """A factory of PostgreSQL databases at the head revision, each dropped at the end
    of the session: copies (``CREATE DATABASE ... TEMPLATE``, ~40 ms) of one database
    migrated once per session, instead of every migration per database (~0.3 s)."""
    from sqlalchemy import make_url

    from app.core.migrate import upgrade_head

    template_url = throwaway_postgres()
    upgrade_head(template_url)  # disposes its engine: no connection blocks the copies
    template = make_url(template_url).database
    return lambda: throwaway_postgres(template=template)


@pytest.fixture(scope="session")
def migrated_sqlite(tmp_path_factory: pytest.TempPathFactory):
    """A factory of SQLite files at the head revision: copies of one migrated once per
    session (closed, so its write-ahead log is checkpointed into the file)."""
    import shutil

    from app.core.migrate import upgrade_head

    template = tmp_path_factory.mktemp("sqlite-template") / "tremor.db"
    upgrade_head(f"sqlite:///{template}")

    def make(path: Path) -> str:
        shutil.copyfile(template, path)
        return f"sqlite:///{path}"

    return make


@pytest.fixture(scope="session", params=["sqlite", pytest.param("postgresql",
                                                                  marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> str:
    """A migrated (``alembic upgrade head``) database on each backend."""
    from app.core.migrate import upgrade_head

    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('sqlite') / 'tremor.db'}"
    else:
        url = request.getfixturevalue("throwaway_postgres")()
    upgrade_head(url)
    return url


@pytest.fixture(scope="session")
def broker_url() -> str:
    """A reachable Redis (skip/fail when unreachable), a database index of its own per
    xdist worker (:func:`tests.service.support.broker_url_of_worker`)."""
    import redis

    from tests.service.support import DEFAULT_BROKER_URL, broker_url_of_worker

    url = broker_url_of_worker(os.environ.get("TREMOR_TEST_BROKER_URL", DEFAULT_BROKER_URL),
                               worker_number())
    try:
        client = redis.Redis.from_url(url, socket_connect_timeout=2, socket_timeout=2)
        client.ping()
        client.close()
    except Exception as exc:  # noqa: BLE001
        require_service("Redis", f"{url}: {exc}")
    return url


@pytest.fixture(scope="session")
def settings(database_url: str, tmp_path_factory: pytest.TempPathFactory) -> Settings:
    from tests.service.support import make_test_settings

    return make_test_settings(database_url, tmp_path_factory.mktemp("data"))


@pytest.fixture(scope="session")
def app(settings: Settings) -> FastAPI:
    from app.main import create_app

    return create_app(settings)


@pytest.fixture
def clean_db(app: FastAPI) -> Iterator[Engine]:
    """Empty tables and real commits (the module's docstring); emptied again afterwards,
    so that the rolled-back tests after it start from empty tables too."""
    from tests.service.support import delete_all_rows

    engine: Engine = app.state.engine
    delete_all_rows(engine)
    yield engine
    delete_all_rows(engine)


@pytest.fixture
def isolated_db(request: pytest.FixtureRequest, app: FastAPI) -> Iterator[None]:
    """The shared app's database for one test: a rolled-back outer transaction, or empty
    tables and real commits for the tests that need them (the module's docstring)."""
    from sqlalchemy.orm import sessionmaker

    from tests.service.support import commits_for_real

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
    from fastapi.testclient import TestClient

    with TestClient(app) as test_client:
        yield test_client


@pytest.fixture
def client(_running_client: TestClient, isolated_db: None) -> TestClient:
    """An HTTP client on the app, over empty tables (``isolated_db``)."""
    _running_client.cookies.clear()
    return _running_client


@pytest.fixture
def actors(app: FastAPI, isolated_db: None, settings: Settings) -> Actors:
    from app.core.db import session_scope
    from app.models import Role, Site
    from tests.service.support import Actors, _station, _user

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


@pytest.fixture
def patient_data(app: FastAPI, actors: Actors) -> PatientData:
    from app.core.db import session_scope
    from tests.service.support import PatientData, add_patient, add_session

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
    from fastapi.testclient import TestClient

    with TestClient(ingest_app) as client:
        yield client
