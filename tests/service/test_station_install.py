"""The station install on a fresh virtual environment (the base dependencies only): the
upload client, the watcher, the local bundle check and ``tremor research table`` work
against a real service, and none of the service's packages is there or imported."""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
from fastapi import FastAPI

from tests.analysis.bundle_factory import make_bundle
from tests.service.ingest_helpers import live_server, row_counts
from tests.service.station_venv import SERVER_PACKAGES, base_requirements, make_station_venv

pytestmark = pytest.mark.skipif(os.name == "nt", reason="the venv is linked with symlinks")


@pytest.fixture(scope="module")
def station_python(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_station_venv(tmp_path_factory.mktemp("station-venv") / "venv")


def _run(python: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TREMOR_", "PYTHON"))}
    return subprocess.run([str(python), *args], capture_output=True, text=True, env=env,
                          timeout=timeout)


def test_the_base_dependencies_name_no_server_package() -> None:
    names = {r.name.lower().replace("-", "_") for r in base_requirements()}
    assert names.isdisjoint(SERVER_PACKAGES), names & set(SERVER_PACKAGES)
    assert "requests" in names  # the HTTP client of upload, watch and research table


def test_the_station_install_has_no_server_package(station_python: Path) -> None:
    probe = ("import importlib.util, json; print(json.dumps({n: importlib.util.find_spec(n) "
             f"is not None for n in {list(SERVER_PACKAGES)!r}}}))")
    found = json.loads(_run(station_python, "-c", probe).stdout)
    assert not any(found.values()), found


def test_station_entry_points_import_no_server_package(station_python: Path) -> None:
    code = ("import sys, json\n"
            "import app.client.cli, app.client.watch, app.client.watch_cli, "
            "app.client.bundle_check, app.research.cli, app.research.table, app.cli\n"
            "from app.cli import build_parser\n"
            "build_parser(None)\n"  # every command's arguments, as `tremor --help`
            f"print(json.dumps(sorted(n for n in sys.modules if n.split('.')[0] in "
            f"{list(SERVER_PACKAGES)!r})))")
    r = _run(station_python, "-c", code)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == []


def test_a_service_command_on_the_station_install_names_the_extra(station_python: Path) -> None:
    r = _run(station_python, "-m", "app.cli", "site", "list")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert 'pip install "tremor[' in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_upload_help_is_quick_on_the_station_install(station_python: Path) -> None:
    r = _run(station_python, "-m", "app.cli", "upload", "--help")
    assert r.returncode == 0 and "--wait" in r.stdout


@pytest.mark.slow  # 3.8 s on the idle machine (fast tier: under 1 s a test)
def test_upload_watch_and_research_table_work_from_the_station_install(
        station_python: Path, ingest_app: FastAPI, actors, tmp_path: Path) -> None:
    bundle = make_bundle(tmp_path / "bundle", station_id="station-a-1")
    folder = tmp_path / "export"
    make_bundle(folder / "b2", station_id="station-a-1",
                manifest_overrides={"patient": {"external_id": "MRN-W"}})
    with live_server(ingest_app) as base:
        sent = _run(station_python, "-m", "app.cli", "upload", str(bundle), "--url", base,
                    "--key", actors.station_key, "--state-file", str(tmp_path / "s.json"),
                    "--progress", "log")
        assert sent.returncode == 0, sent.stderr
        assert "checking done: 100%" in sent.stderr  # the local check ran there
        watched = _run(station_python, "-m", "app.cli", "station", "watch", str(folder),
                       "--url", base, "--key", actors.station_key, "--once",
                       "--settle-s", "0")
        assert watched.returncode == 0, watched.stderr
        table = _run(station_python, "-m", "app.cli", "research", "table", "--url", base,
                     "--token", actors.token("researcher"))
        assert table.returncode == 0, table.stderr
        assert "POFF" in table.stdout
    with ingest_app.state.sessionmaker() as db:
        assert row_counts(db)["sessions"] == 2



def test_every_registered_command_is_found_by_its_name() -> None:
    """``tremor X`` imports only X's module: every command a module registers must be
    in :data:`app.cli.COMMANDS` under that module (else it would be unreachable)."""
    import argparse
    import importlib

    from app.cli import COMMAND_MODULES, COMMANDS

    registered: dict[str, str] = {}
    for module in COMMAND_MODULES:
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers()
        importlib.import_module(module).register(sub)
        registered |= dict.fromkeys(sub.choices, module)
    assert registered == COMMANDS
