"""`tremor migrate`, `site add`, `station add`, `user add` against the real databases."""
from __future__ import annotations

import io
import os

import pytest
from fastapi.testclient import TestClient

from app.cli import main
from app.core.config import get_settings
from tests.service.support import TEST_PASSWORD


@pytest.fixture
def configured(monkeypatch: pytest.MonkeyPatch, database_url: str, clean_db):
    for name in list(os.environ):
        if name.startswith("TREMOR_"):
            monkeypatch.delenv(name)
    monkeypatch.setenv("TREMOR_DATABASE_URL", database_url)
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_station_add_prints_only_the_key(configured, capsys, client: TestClient) -> None:
    assert main(["migrate"]) == 0  # already at head: a no-op
    assert main(["site", "add", "Clinic X"]) == 0
    capsys.readouterr()
    assert main(["station", "add", "x-station-1", "--site", "Clinic X"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and out.startswith("tsk_")
    key = out.strip()
    me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {key}"}).json()
    assert (me["name"], me["site_name"]) == ("x-station-1", "Clinic X")


def test_user_add_then_login(configured, capsys, monkeypatch, client: TestClient) -> None:
    assert main(["site", "add", "Clinic Y"]) == 0
    assert main(["user", "add", "Doc@Y.example", "--role", "clinician", "--site", "Clinic Y",
                 "--password", TEST_PASSWORD]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("another long password\n"))
    assert main(["user", "add", "r@y.example", "--role", "researcher", "--site", "Clinic Y",
                 "--password", "-"]) == 0
    for email, password in (("doc@y.example", TEST_PASSWORD),
                            ("r@y.example", "another long password")):
        response = client.post("/api/v1/auth/token",
                               data={"username": email, "password": password})
        assert response.status_code == 200, response.text


@pytest.mark.parametrize(("argv", "message"), [
    (["station", "add", "s", "--site", "Nowhere"], "no site named 'Nowhere'"),
    (["user", "add", "a@b.example", "--role", "admin", "--site", "Nowhere",
      "--password", TEST_PASSWORD], "no site named 'Nowhere'"),
    (["user", "add", "a@b.example", "--role", "admin", "--site", "Nowhere",
      "--password", "short"], "at least 10 characters"),
])
def test_errors_name_the_problem(configured, capsys, argv: list[str], message: str) -> None:
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert message in captured.err and captured.out == ""


def test_site_list_and_a_missing_site_names_the_sites(configured, capsys) -> None:
    assert main(["site", "add", "Clinic L"]) == 0
    assert main(["station", "add", "--site", "Clinic L"]) == 0  # the default name
    capsys.readouterr()
    assert main(["site", "list"]) == 0
    rows = [line.split("\t") for line in capsys.readouterr().out.splitlines()]
    assert [(r[0], r[2]) for r in rows] == [("Clinic L", "1 station")]
    assert main(["station", "add", "s", "--site", "Clinic M"]) == 2
    err = capsys.readouterr().err
    assert "no site named 'Clinic M'" in err and "'Clinic L'" in err


def test_station_add_without_a_name_is_the_simulators_default_station(configured, capsys,
                                                                      client: TestClient) -> None:
    from app.analysis.io.defaults import DEFAULT_STATION_ID
    from app.analysis.phantom import SimulationParams

    assert main(["site", "add", "Clinic N"]) == 0
    capsys.readouterr()
    assert main(["station", "add", "--site", "Clinic N"]) == 0
    key = capsys.readouterr().out.strip()
    me = client.get("/api/v1/stations/me", headers={"Authorization": f"Bearer {key}"}).json()
    assert me["station_id"] == DEFAULT_STATION_ID == SimulationParams().station_id


def test_duplicates_are_refused(configured, capsys) -> None:
    assert main(["site", "add", "Clinic Z"]) == 0
    assert main(["site", "add", "Clinic Z"]) == 2
    assert "already exists" in capsys.readouterr().err


def test_command_line_changes_are_audited(configured, capsys, db) -> None:
    from sqlalchemy import select

    from app.models import ActorType, AuditEvent

    assert main(["site", "add", "Clinic W"]) == 0
    assert main(["user", "add", "owner@w.example", "--role", "owner", "--site", "Clinic W",
                 "--password", TEST_PASSWORD]) == 0
    assert main(["station", "add", "w-station-1", "--site", "Clinic W"]) == 0
    key = capsys.readouterr().out.strip().splitlines()[-1]
    events = list(db.scalars(select(AuditEvent).order_by(AuditEvent.id)))
    assert [(e.action, e.actor_type) for e in events] == [
        ("admin.site.create", ActorType.system), ("admin.user.create", ActorType.system),
        ("admin.station.create", ActorType.system)]
    assert events[1].changes["after"]["role"] == "owner"
    stored = " ".join(str(e.changes) for e in events)
    assert TEST_PASSWORD not in stored and key not in stored
@pytest.fixture
def unconfigured_folder(monkeypatch: pytest.MonkeyPatch, tmp_path):
    """A fresh folder as the working directory, the embedded default's SQLite URL."""
    for name in list(os.environ):
        if name.startswith("TREMOR_"):
            monkeypatch.delenv(name)
    monkeypatch.chdir(tmp_path)
    get_settings.cache_clear()
    yield tmp_path
    get_settings.cache_clear()


ADMIN_COMMANDS = [
    ["site", "add", "Clinic Z"],
    ["station", "add", "z-1", "--site", "Clinic Z"],
    ["user", "add", "a@z.example", "--role", "admin", "--site", "Clinic Z",
     "--password", TEST_PASSWORD],
]


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("argv", ADMIN_COMMANDS)
def test_a_missing_database_is_one_line_naming_tremor_migrate(unconfigured_folder, capsys,
                                                              argv) -> None:
    assert main(argv) == 2
    line = _one_line(capsys.readouterr().err)
    assert "no database at" in line and "tremor migrate" in line
    assert not (unconfigured_folder / "var" / "tremor.db").exists()  # not created empty
    (unconfigured_folder / "var").mkdir(exist_ok=True)
    assert main(argv) == 2
    assert "tremor migrate" in _one_line(capsys.readouterr().err)
    assert not (unconfigured_folder / "var" / "tremor.db").exists()


def test_an_unmigrated_or_unreachable_database_is_one_line(unconfigured_folder, monkeypatch,
                                                           capsys) -> None:
    import sqlite3

    db = unconfigured_folder / "empty.db"
    sqlite3.connect(db).close()  # a file with no tables
    monkeypatch.setenv("TREMOR_DATABASE_URL", f"sqlite:///{db}")
    get_settings.cache_clear()
    assert main(ADMIN_COMMANDS[0]) == 2
    assert "has no tables yet; run `tremor migrate`" in _one_line(capsys.readouterr().err)
    assert main(["migrate"]) == 0
    capsys.readouterr()
    assert main(ADMIN_COMMANDS[0]) == 0

    monkeypatch.setenv("TREMOR_DATABASE_URL",
                       "postgresql+psycopg://nobody:secret@127.0.0.1:1/none")
    get_settings.cache_clear()
    for argv in (ADMIN_COMMANDS[1], ["migrate"]):
        assert main(argv) == 2
        line = _one_line(capsys.readouterr().err)
        assert "127.0.0.1:1" in line and "secret" not in line


def test_a_database_behind_the_code_names_both_revisions(configured, database_url, capsys
                                                         ) -> None:
    from alembic import command

    from app.core.migrate import alembic_config

    command.downgrade(alembic_config(database_url), "0001")
    try:
        assert main(ADMIN_COMMANDS[0]) == 2
        line = _one_line(capsys.readouterr().err)
        assert "at revision 0001" in line and "tremor migrate" in line
    finally:
        command.upgrade(alembic_config(database_url), "head")
