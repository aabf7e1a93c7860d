"""The station asks the service first: a URL without scheme, a port that is not HTTP, a
key of another station, all said before the bundle is read, packed or sent; Ctrl-C is
one line and exit 130, and the upload resumes.

Real uvicorn servers and real sockets on loopback; ``tremor upload`` as a subprocess
where a signal is sent to it.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from fastapi import FastAPI

from app.cli import main
from app.client.errors import INTERRUPTED_EXIT, ServiceNotFound, UsageError
from app.client.service import ASK_DEADLINE_S, ask_service
from tests.analysis.bundle_factory import make_bundle
from tests.service.ingest_helpers import HoldingProxy, data_files, live_server, row_counts


def _upload(bundle: Path, url: str, key: str, state: Path, *extra: str) -> list[str]:
    return ["upload", str(bundle), "--url", url, "--key", key, "--state-file", str(state),
            "--progress", "log", *extra]


def _lines(err: str) -> list[str]:
    assert "Traceback" not in err, err
    return [line for line in err.splitlines() if line.strip()]


@contextmanager
def _raw_server(answer: bytes | None) -> Iterator[int]:
    """A TCP listener that sends ``answer`` to every connection and closes it (``None``:
    accepts and says nothing): something on the port that is not HTTP."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    held: list[socket.socket] = []
    stop = threading.Event()

    def serve() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if answer is None:
                held.append(conn)
                continue
            try:
                conn.recv(4096)
                conn.sendall(answer)
            finally:
                conn.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield server.getsockname()[1]
    finally:
        stop.set()
        thread.join(5)
        server.close()
        for conn in held:
            conn.close()


def test_a_url_without_scheme_is_a_usage_error_at_once(tmp_path: Path, capsys) -> None:
    root = make_bundle(tmp_path / "bundle")
    started = time.monotonic()
    code = main(_upload(root, "127.0.0.1:8000", "tsk_x", tmp_path / "s.json"))
    elapsed_s = time.monotonic() - started
    (line,) = _lines(capsys.readouterr().err)
    assert code == UsageError.exit_code == 2 and elapsed_s < 1.0
    assert "http://127.0.0.1:8000" in line  # the URL it probably meant


@pytest.mark.parametrize("answer", [
    b"\x00\x00\x00\x08\x04\xd2\x16/",  # a binary protocol (PostgreSQL's SSL request shape)
    b"SSH-2.0-OpenSSH_9.6\r\n",
    # accepts and never answers: waits out the whole 10 s deadline (the same silence
    # under a 1.5 s deadline is the test below)
    pytest.param(None, marks=pytest.mark.slow),
], ids=["binary", "ssh", "silent"])
def test_a_port_that_is_not_http_is_exit_4_within_the_deadline(
        tmp_path: Path, capsys, answer: bytes | None) -> None:
    root = make_bundle(tmp_path / "bundle")
    with _raw_server(answer) as port:
        started = time.monotonic()
        code = main(_upload(root, f"http://127.0.0.1:{port}", "tsk_x", tmp_path / "s.json"))
        elapsed_s = time.monotonic() - started
    lines = _lines(capsys.readouterr().err)
    assert code == ServiceNotFound.exit_code == 4, lines
    assert elapsed_s < ASK_DEADLINE_S + 1.0
    assert "check --url" in lines[-1]
    assert not any("checking" in ln or "packing" in ln for ln in lines)  # nothing read


@pytest.mark.slow  # 1.6 s on the idle machine (fast tier: under 1 s a test)
def test_a_silent_port_is_not_found_within_a_short_deadline() -> None:
    with _raw_server(None) as port:
        started = time.monotonic()
        with pytest.raises(ServiceNotFound, match="no HTTP answer within 1.5 s"):
            ask_service(f"http://127.0.0.1:{port}", "tsk_x", deadline_s=1.5)
        elapsed_s = time.monotonic() - started
    assert 1.0 < elapsed_s < 1.5 + 1.0


def test_stations_me_names_the_keys_station_and_site(ingest_client, actors) -> None:
    r = ingest_client.get("/api/v1/stations/me", headers=actors.headers("station"))
    assert r.status_code == 200
    body = r.json()
    assert body["service"] == "tremor" and body["station_id"] == "station-a-1"
    assert body["site_name"] == "Site A" and body["max_upload_bytes"] > 0
    assert ingest_client.get("/api/v1/stations/me",
                             headers=actors.headers("clinician")).status_code == 403


def test_a_bundle_of_another_station_is_refused_before_a_byte_is_read_or_sent(
        ingest_app: FastAPI, actors, tmp_path: Path, capsys) -> None:
    root = make_bundle(tmp_path / "bundle", station_id="station-b-1")
    with live_server(ingest_app) as base:
        code = main(_upload(root, base, actors.station_key, tmp_path / "s.json"))
    lines = _lines(capsys.readouterr().err)
    assert code == 2
    assert any("'station-b-1'" in ln and "'station-a-1'" in ln for ln in lines), lines
    assert any("nothing was sent" in ln for ln in lines)
    # neither checked (hashed), packed nor sent: the manifest alone decided
    assert not any(step in ln for ln in lines for step in ("checking", "packing", "sending"))
    assert data_files(Path(ingest_app.state.settings.data_dir), include_uploads=True) == []
    with ingest_app.state.sessionmaker() as db:
        assert row_counts(db)["sessions"] == 0


def _tremor(*args: str, env_extra: dict[str, str] | None = None) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env_extra or {})}
    return subprocess.Popen([sys.executable, "-m", "app.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


@pytest.mark.skipif(os.name == "nt", reason="SIGINT to a child process is POSIX")
@pytest.mark.slow  # 1.6 s on the idle machine (fast tier: under 1 s a test)
def test_ctrl_c_while_asking_the_service_is_one_line_and_exit_130(tmp_path: Path) -> None:
    root = make_bundle(tmp_path / "bundle")
    with _raw_server(None) as port:  # the question hangs: Ctrl-C arrives meanwhile
        proc = _tremor("upload", str(root), "--url", f"http://127.0.0.1:{port}", "--key",
                       "tsk_x", "--state-file", str(tmp_path / "s.json"), "--progress", "log")
        time.sleep(1.5)  # past the imports, inside the question
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == INTERRUPTED_EXIT == 130
    lines = _lines(err)
    assert len(lines) == 1 and "interrupted" in lines[0], lines


@pytest.mark.skipif(os.name == "nt", reason="SIGINT to a child process is POSIX")
def test_ctrl_c_at_start_up_is_one_line_and_exit_130(tmp_path: Path) -> None:
    """SIGINT while the command's modules are still being imported (``simulate`` imports
    the renderer, OpenCV and SciPy: the longest start-up), or just after. (Before the
    interpreter has imported ``app.cli``, about 0.1 s, no program can answer Ctrl-C.)"""
    proc = _tremor("simulate", str(tmp_path / "out"), "--seconds", "4", "--shake-s", "0.5")
    time.sleep(0.8)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == INTERRUPTED_EXIT, err
    lines = _lines(err)
    assert lines[-1] == "tremor: interrupted", lines
    assert sum("interrupted" in ln for ln in lines) == 1


@pytest.mark.slow  # three renders interrupted after 1.5, 2 and 2.5 s: 6 s
@pytest.mark.skipif(os.name == "nt", reason="SIGINT to a child process is POSIX")
def test_ctrl_c_while_the_phantom_renders_is_exit_130_every_time(tmp_path: Path) -> None:
    """The renderer's video thread and encoder are interrupted too: the process still
    ends with 130, not killed by the signal (status -2), whenever Ctrl-C comes."""
    codes = []
    for i, delay_s in enumerate((1.5, 2.0, 2.5)):
        proc = _tremor("simulate", str(tmp_path / f"out{i}"), "--seconds", "8",
                       "--shake-s", "0.5")
        time.sleep(delay_s)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        codes.append(proc.returncode)
        assert "Traceback" not in err
    assert codes == [INTERRUPTED_EXIT] * 3


@pytest.mark.skipif(os.name == "nt", reason="SIGINT to a child process is POSIX")
@pytest.mark.slow  # 2.8 s on the idle machine (fast tier: under 1 s a test)
def test_ctrl_c_while_sending_is_one_line_exit_130_and_the_upload_resumes(
        ingest_app: FastAPI, actors, tmp_path: Path) -> None:
    root = make_bundle(tmp_path / "bundle", station_id="station-a-1", n_frames=200,
                       width=320, height=240)
    state = tmp_path / "state.json"
    args = ["upload", str(root), "--key", actors.station_key, "--state-file", str(state),
            "--progress", "log", "--chunk-mb", "0.25", "--format", "tar"]
    with live_server(ingest_app) as base:
        # the first chunk reaches the service, the second stalls: Ctrl-C while sending
        proxy = HoldingProxy(int(base.rsplit(":", 1)[1]), hold_after=400_000)
        try:
            proc = _tremor(*args, "--url", f"http://127.0.0.1:{proxy.port}")
            assert proxy.held.wait(60), "the upload never reached the second chunk"
            time.sleep(0.3)
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=30)
        finally:
            proxy.close()
        assert proc.returncode == INTERRUPTED_EXIT, err
        lines = _lines(err)
        assert "interrupted" in lines[-1] and "resume" in lines[-1]
        assert sum("interrupted" in ln for ln in lines) == 1
        assert state.exists()  # the tus upload's URL, for the next run
        again = subprocess.run([sys.executable, "-m", "app.cli", *args, "--url", base],
                               capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    started = [ln for ln in again.stderr.splitlines() if "sending started" in ln]
    assert len(started) == 1 and "started: 0%" not in started[0], again.stderr  # resumed
    with ingest_app.state.sessionmaker() as db:
        assert row_counts(db)["sessions"] == 1


@pytest.mark.slow  # 1.6 s on the idle machine (fast tier: under 1 s a test)
def test_simulate_writes_the_keys_station_and_a_default_that_station_add_uses(
        ingest_app: FastAPI, actors, tmp_path: Path, capsys, monkeypatch) -> None:
    import json

    from app.analysis.io.defaults import DEFAULT_STATION_ID

    small = ["--seconds", "2", "--width", "160", "--height", "90", "--shake-s", "0.5"]
    with live_server(ingest_app) as base:
        assert main(["simulate", str(tmp_path / "keyed"), *small, "--url", base,
                     "--key", actors.station_key]) == 0
        # and the bundle it wrote goes up with that key
        assert main(_upload(tmp_path / "keyed" / "bundle", base, actors.station_key,
                            tmp_path / "s.json")) == 0
    manifest = json.loads((tmp_path / "keyed" / "bundle" / "manifest.json").read_text())
    assert manifest["station_id"] == "station-a-1"
    assert main(["simulate", str(tmp_path / "plain"), *small]) == 0
    manifest = json.loads((tmp_path / "plain" / "bundle" / "manifest.json").read_text())
    assert manifest["station_id"] == DEFAULT_STATION_ID
    assert main(["simulate", str(tmp_path / "named"), *small, "--station-id", "ws1"]) == 0
    manifest = json.loads((tmp_path / "named" / "bundle" / "manifest.json").read_text())
    assert manifest["station_id"] == "ws1"
    capsys.readouterr()
    monkeypatch.delenv("TREMOR_STATION_KEY", raising=False)
    assert main(["simulate", str(tmp_path / "nokey"), *small, "--url", "http://x:1"]) == 2
    assert "--key" in capsys.readouterr().err
