"""The result at the station: ``tremor upload --wait`` and the watcher print the analysis
outcome per limb (a phantom: its verdict, frequency, peak-to-peak and scale estimate; a
bundle whose analysis fails: the reason and "record again").

The embedded default's pipeline (SQLite, in-process executor) behind a real uvicorn
server; the uploads are real ``tremor`` commands.
"""
from __future__ import annotations

import re
import shutil
import uuid
from pathlib import Path

import pytest

from app.analysis.io.defaults import DEFAULT_STATION_ID
from app.cli import main
from app.client.errors import ANALYSIS_FAILED_EXIT, NOT_ANALYSED_EXIT, NOT_MEASURABLE_EXIT
from app.client.result import result_exit_code, result_lines
from app.client.watch import WatchConfig, Watcher
from app.core.db import make_engine, make_sessionmaker, session_scope
from app.core.migrate import upgrade_head
from app.core.security import hash_station_key
from app.main import create_app
from app.models import Site, Station
from app.pipeline import handoff
from app.pipeline.config import PipelineSettings
from app.pipeline.inprocess import InProcessExecutor
from app.store import LocalStore
from tests.pipeline.conftest import PHANTOM
from tests.service.ingest_helpers import live_server
from tests.service.support import make_test_settings

pytestmark = pytest.mark.slow

PIPELINE = PipelineSettings(lease_s=5, progress_interval_s=0.2, sweep_every_s=0,
                            requeue_after_s=600)


@pytest.fixture
def service(tmp_path: Path):
    """The API and the in-process pipeline on one SQLite database; a station of the
    simulator's default id and its key."""
    url = f"sqlite:///{tmp_path / 'tremor.db'}"
    upgrade_head(url)
    engine = make_engine(url)
    factory = make_sessionmaker(engine)
    key = f"tsk_wait-{uuid.uuid4().hex}"
    with session_scope(factory) as db:
        site = Site(name="Wait clinic")
        db.add_all([site, Station(name="station-1", station_id=DEFAULT_STATION_ID, site=site,
                                  key_hash=hash_station_key(key), key_prefix=key[:12])])
    executor = InProcessExecutor(factory, LocalStore(tmp_path / "data"), PIPELINE)
    previous = handoff.install(executor)
    app = create_app(make_test_settings(url, tmp_path / "data"))
    try:
        with live_server(app) as base:
            yield base, key
    finally:
        handoff.install(previous)
        executor.shutdown(wait=True)
        app.state.engine.dispose()
        engine.dispose()


def _upload_wait(bundle: Path, base: str, key: str, state: Path) -> list[str]:
    return ["upload", str(bundle), "--url", base, "--key", key, "--state-file", str(state),
            "--progress", "none", "--wait", "--wait-timeout-s", "240"]


@pytest.fixture(scope="module")
def dark_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The phantom at half the frame rate throughout (the Kinect in low light): valid, but
    its forearm cannot be tracked, so the analysis finds it not measurable."""
    from app.analysis.phantom import SimulationParams, simulate_bundle

    out = tmp_path_factory.mktemp("dark")
    return simulate_bundle(out, SimulationParams(**PHANTOM, low_light_after_s=0.0)).bundle_dir


def test_upload_wait_prints_the_verdict_line_or_the_reason(
        service, phantom_bundle: Path, dark_bundle: Path, tmp_path: Path, capsys) -> None:
    base, key = service
    code = main(_upload_wait(phantom_bundle, base, key, tmp_path / "s.json"))
    out = capsys.readouterr().out.splitlines()
    assert code == 0, out
    session_id, limb, report = out
    uuid.UUID(session_id)
    # the phantom: 5 Hz, 8 mm peak to peak (tests/pipeline/conftest.py PHANTOM)
    found = re.match(r"right_forearm: tremor, ([\d.]+) Hz, ([\d.]+) mm peak to peak", limb)
    assert found, limb
    assert abs(float(found[1]) - 5.0) < 0.3 and abs(float(found[2]) - 8.0) < 2.0
    assert "MDS-UPDRS" in limb and "estimates from the measurement" in limb
    assert report == f"report: {base}/sessions/{session_id}"

    code = main(_upload_wait(dark_bundle, base, key, tmp_path / "s.json"))
    out = capsys.readouterr().out.splitlines()
    assert code == NOT_MEASURABLE_EXIT == 6, out
    # the report's advice (led by "record again"), or the verdict's first reason after it
    prefix = "right_forearm: not measurable; "
    assert out[1].startswith(prefix) and out[1][len(prefix):].lower().startswith(
        "record again"), out
    assert len(out[1]) > len(prefix) + len("record again: ") + 10  # says how
    assert out[2].startswith("report: ")


def test_a_failed_analysis_is_its_reason_and_record_again() -> None:
    """The lines of a failed session's result, as the service answers it."""
    failed = {"finished": True, "status": "failed", "error": "no WristRight in body.csv",
              "advice": "record again once the reason is understood", "limbs": [],
              "report_url": "http://h/sessions/1"}
    assert result_lines(failed) == [
        "analysis failed: no WristRight in body.csv; record again once the reason is "
        "understood", "report: http://h/sessions/1"]
    assert result_exit_code(failed) == ANALYSIS_FAILED_EXIT == 7
    assert result_exit_code(None) == NOT_ANALYSED_EXIT == 8


def test_the_watcher_logs_and_journals_each_bundles_outcome(
        service, phantom_bundle: Path, tmp_path: Path, caplog) -> None:
    import logging

    base, key = service
    folder = tmp_path / "export"
    shutil.copytree(phantom_bundle, folder / "phantom")
    caplog.set_level(logging.INFO, logger="tremor.station.watch")
    watcher = Watcher(WatchConfig(folder=folder, url=base, key=key, settle_s=0.0,
                                  interval_s=0.1, retries=1, wait_timeout_s=240))
    try:
        report = watcher.run_once(wait=True, poll_s=0.5)
        (entry,) = watcher.journal.entries()
    finally:
        watcher.close()
    assert report.sent == ["phantom"] and report.results == {"phantom": 0}
    assert entry.result_state == "done" and entry.result_code == 0
    assert entry.result is not None and entry.result.startswith("right_forearm: tremor, ")
    assert "phantom: right_forearm: tremor, " in caplog.text and "phantom: report: " in caplog.text
