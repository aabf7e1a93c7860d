"""``tremor station watch``: a folder of bundles uploaded once, through a kill mid-upload,
a server restart and a server that is down; nothing sent twice, nothing deleted.

Real uvicorn servers on loopback (restarted on the same port), the watcher both in
process and as a real ``tremor`` process killed half-way through an upload.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fastapi import FastAPI

from app.client.journal import BundleState, Journal
from app.client.watch import SENT_DIR, WatchConfig, Watcher, bundle_fingerprint
from tests.analysis.bundle_factory import make_bundle
from tests.service.ingest_helpers import HoldingProxy, live_server, phantom_bundle_dir, row_counts

REPO = Path(__file__).resolve().parents[2]
STATION = "station-a-1"


def _bundle(folder: Path, name: str, mrn: str, **overrides) -> Path:
    return make_bundle(folder / name, station_id=STATION,
                       manifest_overrides={"patient": {"external_id": mrn}, **overrides})


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(folder: Path, url: str, key: str, **kw) -> WatchConfig:
    return WatchConfig(folder=folder, url=url, key=key, settle_s=0.0, interval_s=0.1,
                       retries=1, chunk_bytes=64 << 10, **kw)


def _sessions(app: FastAPI) -> int:
    with app.state.sessionmaker() as db:
        return row_counts(db)["sessions"]


@pytest.mark.slow  # 5.2 s on the idle machine (fast tier: under 1 s a test)
def test_a_folder_is_uploaded_once_and_nothing_is_sent_twice(
        ingest_app: FastAPI, actors, tmp_path: Path) -> None:
    folder = tmp_path / "export"
    folder.mkdir()
    _bundle(folder, "2026-12-01-a", "MRN-1")
    _bundle(folder, "2026-12-01-b", "MRN-2")
    bad = _bundle(folder, "2026-12-01-bad", "MRN-3", limb="right_knee")
    partial = _bundle(folder, "2026-12-01-partial", "MRN-4")
    (partial / "kinect" / "body.csv").rename(partial / "body.csv.tmp")  # still being copied

    with live_server(ingest_app, _free_port()) as base:
        watcher = Watcher(_config(folder, base, actors.station_key))
        try:
            report = watcher.run_once()
            assert sorted(report.sent) == ["2026-12-01-a", "2026-12-01-b"]
            assert report.refused == ["2026-12-01-bad"] and report.failure is None
            assert report.waiting == ["2026-12-01-partial"]
            assert _sessions(ingest_app) == 2
            assert sorted(p.name for p in (folder / SENT_DIR).iterdir()) == [
                "2026-12-01-a", "2026-12-01-b"]
            assert bad.is_dir() and partial.is_dir()  # nothing deleted, nothing moved

            # the copy finishes: the bundle is taken on the next scan; nothing else is re-sent
            (partial / "body.csv.tmp").rename(partial / "kinect" / "body.csv")
            again = watcher.run_once()
            assert again.sent == ["2026-12-01-partial"] and again.refused == []
            assert _sessions(ingest_app) == 3
            assert watcher.run_once().sent == []
            assert _sessions(ingest_app) == 3
            states = {e.name: e.state for e in watcher.journal.entries()}
            assert states == {"2026-12-01-a": BundleState.sent, "2026-12-01-b": BundleState.sent,
                              "2026-12-01-bad": BundleState.refused,
                              "2026-12-01-partial": BundleState.sent}
            assert all(e.session_id for e in watcher.journal.entries()
                       if e.state is BundleState.sent)
        finally:
            watcher.close()


@pytest.mark.slow  # 1.7 s on the idle machine (fast tier: under 1 s a test)
def test_a_server_that_is_down_is_waited_for_and_the_bundle_goes_once_it_is_back(
        ingest_app: FastAPI, actors, tmp_path: Path) -> None:
    folder = tmp_path / "export"
    folder.mkdir()
    _bundle(folder, "b1", "MRN-1")
    port = _free_port()
    watcher = Watcher(_config(folder, f"http://127.0.0.1:{port}", actors.station_key))
    try:
        report = watcher.scan()
        assert report.failure is not None and report.failure.exit_code == 5
        assert (folder / "b1").is_dir() and not (folder / SENT_DIR).exists()
        with live_server(ingest_app, port):
            assert watcher.scan().sent == ["b1"]
    finally:
        watcher.close()
    assert _sessions(ingest_app) == 1


def test_a_settling_bundle_is_taken_only_once_its_files_stop_changing(tmp_path: Path) -> None:
    root = make_bundle(tmp_path / "b", station_id=STATION)
    first, _ = bundle_fingerprint(root)
    assert first is not None
    with open(root / "kinect" / "frames.csv", "a") as f:
        f.write("")
    os.utime(root / "kinect" / "frames.csv", ns=(1, 1))
    second, _ = bundle_fingerprint(root)
    assert second is not None and second != first
    (root / "manifest.json").unlink()
    assert bundle_fingerprint(root) == (None, "no manifest.json yet")

    now = [0.0]
    watcher = Watcher(WatchConfig(folder=tmp_path, url="http://127.0.0.1:9", key="k",
                                  settle_s=5.0), clock=lambda: now[0])
    try:
        assert not watcher._settled("b", "f1")
        now[0] = 4.9
        assert not watcher._settled("b", "f1")
        now[0] = 5.0
        assert watcher._settled("b", "f1")
        assert not watcher._settled("b", "f2")  # changed: the wait starts again
    finally:
        watcher.close()


def _watch_process(folder: Path, url: str, key: str, log: Path) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TREMOR_")}
    return subprocess.Popen(
        [sys.executable, "-m", "app.cli", "station", "watch", str(folder), "--url", url,
         "--key", key, "--once", "--settle-s", "0", "--chunk-mb", "0.0625", "--retries", "4",
         "--log-file", str(log)],
        cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@pytest.mark.timeout(300)
@pytest.mark.slow  # 3.2 s on the idle machine (fast tier: under 1 s a test)
def test_the_watcher_killed_mid_upload_resumes_after_a_server_restart(
        ingest_app: FastAPI, actors, tmp_path: Path) -> None:
    folder = tmp_path / "export"
    folder.mkdir()
    phantom_bundle_dir(folder / "phantom-run")  # writes folder/phantom-run/bundle
    bundle = folder / "phantom-run" / "bundle"
    bundle.rename(folder / "p1")
    (folder / "phantom-run").rename(tmp_path / "phantom-truth")
    size = sum(p.stat().st_size for p in (folder / "p1").rglob("*") if p.is_file())
    port = _free_port()
    log = tmp_path / "watch.log"
    with live_server(ingest_app, port):
        proxy = HoldingProxy(port, hold_after=size // 2)
        proc = _watch_process(folder, f"http://127.0.0.1:{proxy.port}", actors.station_key, log)
        try:
            assert proxy.held.wait(120), log.read_text() if log.exists() else "no log"
            time.sleep(0.5)
        finally:
            proc.kill()  # TerminateProcess on Windows: no clean-up runs
            proc.wait(30)
            proxy.close()
    assert (folder / "p1").is_dir() and _sessions(ingest_app) == 0
    journal = Journal(folder / ".tremor-watch" / "journal.sqlite")
    try:
        entry = journal.get("p1")
        assert entry is not None and entry.state is BundleState.sending
    finally:
        journal.close()
    state = json.loads((folder / ".tremor-watch" / "uploads.json").read_text())
    assert len(state) == 1  # the unfinished upload's URL, kept for the resume

    with live_server(ingest_app, port) as base:  # the server restarted
        proc = _watch_process(folder, base, actors.station_key, log)
        try:
            assert proc.wait(120) == 0, log.read_text()
        finally:
            proc.kill()
            proc.wait(30)
    text = log.read_text()
    resumed = [ln for ln in text.splitlines() if "sending started" in ln]
    assert len(resumed) == 2 and not resumed[1].split("started: ")[1].startswith("0%"), text
    assert _sessions(ingest_app) == 1
    assert (folder / SENT_DIR / "p1").is_dir() and not (folder / "p1").exists()
    assert json.loads((folder / ".tremor-watch" / "uploads.json").read_text()) == {}


def test_archives_dropped_in_the_folder_are_uploaded_and_other_files_said_skipped(
        ingest_app: FastAPI, actors, tmp_path: Path, caplog) -> None:
    import logging
    import shutil

    from app.analysis.io.bundle_writer import pack_bundle

    folder = tmp_path / "export"
    folder.mkdir()
    made = tmp_path / "made"
    made.mkdir()
    for fmt, name in (("zip", "s1.zip"), ("tar", "s2.tar"), ("tar.gz", "s3.tar.gz")):
        src = _bundle(made, name.split(".")[0], f"MRN-{name}")
        pack_bundle(src, folder / name, fmt)  # type: ignore[arg-type]
        shutil.rmtree(src)
    (folder / "notes.txt").write_text("not a bundle")
    whole = (folder / "s1.zip").read_bytes()
    (folder / "s4.zip").write_bytes(whole[: len(whole) // 2])  # a copy cut short

    caplog.set_level(logging.INFO, logger="tremor.station.watch")
    with live_server(ingest_app, _free_port()) as base:
        watcher = Watcher(_config(folder, base, actors.station_key))
        try:
            report = watcher.run_once()
            assert sorted(report.sent) == ["s1.zip", "s2.tar", "s3.tar.gz"]
            assert report.refused == ["s4.zip"]
            assert _sessions(ingest_app) == 3
            assert sorted(p.name for p in (folder / SENT_DIR).iterdir()) == [
                "s1.zip", "s2.tar", "s3.tar.gz"]
            watcher.run_once()
        finally:
            watcher.close()
    text = caplog.text
    assert text.count("notes.txt: skipped: not a bundle folder nor a .zip, .tar or .tar.gz") == 1
    assert "s4.zip" in text and "cut short" in text
    assert (folder / "notes.txt").exists() and (folder / "s4.zip").exists()  # nothing deleted


def test_watch_of_a_missing_folder_is_a_usage_error(tmp_path: Path, capsys) -> None:
    from app.cli import main

    code = main(["station", "watch", str(tmp_path / "nowhere"), "--url", "http://127.0.0.1:9",
                 "--key", "tsk_x", "--once"])
    err = capsys.readouterr().err
    assert code == 2 and "no such folder" in err and "resume" not in err
    assert len(err.strip().splitlines()) == 1
