"""``tremor upload`` as an unattended station runs it: one-line errors with their exit
codes, the local check before a byte is sent, progress as log lines without a terminal.

Real uvicorn servers on loopback; the "server down" case is a port nobody listens on.
"""
from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest
from fastapi import FastAPI

from app.cli import main
from app.client.errors import (
    AuthenticationFailed,
    BundleRefused,
    ServiceNotFound,
    ServiceUnreachable,
)
from tests.analysis.bundle_factory import make_bundle
from tests.service.ingest_helpers import data_files, live_server, row_counts


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _upload(bundle: Path, url: str, key: str, state: Path, *extra: str) -> list[str]:
    return ["upload", str(bundle), "--url", url, "--key", key, "--state-file", str(state),
            "--progress", "none", *extra]


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_exit_codes_are_distinct_per_kind_of_failure() -> None:
    codes = {cls.exit_code for cls in (AuthenticationFailed, BundleRefused, ServiceNotFound,
                                       ServiceUnreachable)}
    assert len(codes) == 4 and 0 not in codes and 1 not in codes


@pytest.mark.slow  # 1.4 s on the idle machine (fast tier: under 1 s a test)
def test_wrong_key_wrong_path_and_server_down_give_one_line_and_their_codes(
        ingest_app: FastAPI, actors, tmp_path: Path, capsys) -> None:
    root = make_bundle(tmp_path / "bundle", station_id="station-a-1")
    state = tmp_path / "state.json"
    with live_server(ingest_app) as base:
        code = main(_upload(root, base, "tsk_wrong_key_000000000000", state))
        line = _one_line(capsys.readouterr().err)
        assert code == AuthenticationFailed.exit_code == 3
        assert "station key" in line and "401" in line

        code = main(_upload(root, base + "/not/here", actors.station_key, state))
        line = _one_line(capsys.readouterr().err)
        assert code == ServiceNotFound.exit_code == 4
        assert "check --url" in line and "404" in line

    down = f"http://127.0.0.1:{_free_port()}"
    code = main(_upload(root, down, actors.station_key, state, "--retries", "1"))
    line = _one_line(capsys.readouterr().err)
    assert code == ServiceUnreachable.exit_code == 5
    assert "could not be reached" in line and "connection refused" in line
    with ingest_app.state.sessionmaker() as db:
        assert row_counts(db)["sessions"] == 0


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    import pytest

    root = make_bundle(tmp_path / "bundle", station_id="station-a-1")
    down = f"http://127.0.0.1:{_free_port()}"
    with pytest.raises(ServiceUnreachable):
        main(_upload(root, down, "tsk_x", tmp_path / "s.json", "--retries", "0", "--debug"))


def test_a_broken_manifest_is_refused_before_anything_is_sent(
        ingest_app: FastAPI, actors, tmp_path: Path, capsys) -> None:
    bad = make_bundle(tmp_path / "bad", station_id="station-a-1",
                      manifest_overrides={"limb": "right_knee"})
    data = Path(ingest_app.state.settings.data_dir)
    with live_server(ingest_app) as base:
        code = main(_upload(bad, base, actors.station_key, tmp_path / "s.json"))
    err = capsys.readouterr().err
    assert code == 2 and "nothing was sent" in err and "limb" in err
    assert "Traceback" not in err
    assert data_files(data, include_uploads=True) == []  # no upload was even created
    # the same bundle with --no-check goes to the service, which refuses it the same way
    with live_server(ingest_app) as base:
        code = main(_upload(bad, base, actors.station_key, tmp_path / "s.json", "--no-check"))
    err = capsys.readouterr().err
    assert code == 2 and "limb" in err and "nothing was sent" not in err


def test_an_unsafe_archive_is_refused_locally(ingest_app: FastAPI, actors, tmp_path: Path,
                                              capsys) -> None:
    from tests.service.ingest_helpers import zip_bytes

    archive = tmp_path / "evil.zip"
    archive.write_bytes(zip_bytes([("../escape.txt", b"x"), ("manifest.json", b"{}")]))
    with live_server(ingest_app) as base:
        code = main(_upload(archive, base, actors.station_key, tmp_path / "s.json"))
    err = capsys.readouterr().err
    assert code == 2 and "escape.txt" in err and "nothing was sent" in err
    assert data_files(Path(ingest_app.state.settings.data_dir), include_uploads=True) == []


def test_without_a_terminal_progress_is_log_lines_naming_patient_limb_and_date(
        ingest_app: FastAPI, actors, tmp_path: Path, capsys) -> None:
    root = make_bundle(tmp_path / "bundle", station_id="station-a-1")
    manifest = json.loads((root / "manifest.json").read_text())
    label = (f"{manifest['patient']['external_id']} {manifest['limb']} "
             f"{manifest['acquired_at'][:10]}")
    with live_server(ingest_app) as base:
        # pytest's captured stderr is not a terminal: "auto" writes log lines
        code = main(["upload", str(root), "--url", base, "--key", actors.station_key,
                     "--state-file", str(tmp_path / "s.json"), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    out = json.loads(captured.out)
    assert out["label"] == label and len(out["content_sha256"]) == 64 and out["confirmed"]
    lines = captured.err.splitlines()
    for step in ("checking", "packing", "hashing", "sending"):
        started = [ln for ln in lines if f"{label}: {step} started" in ln]
        done = [ln for ln in lines if f"{label}: {step} done: 100%" in ln]
        assert len(started) == 1 and len(done) == 1, captured.err
    assert all(ln[:4].isdigit() and ln[10] == "T" for ln in lines)  # time-stamped


def test_a_web_page_at_the_url_is_not_found_in_one_line(tmp_path: Path, capsys) -> None:
    """A URL that answers, but as a web site (200 and HTML to the creation)."""
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    class Page(BaseHTTPRequestHandler):
        def _page(self) -> None:
            length = int(self.headers.get("Content-Length") or 0)
            self.rfile.read(length)
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(b"<html>intranet</html>")

        do_GET = do_POST = do_HEAD = _page

        def log_message(self, *args) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        root = make_bundle(tmp_path / "bundle", station_id="station-a-1")
        code = main(_upload(root, f"http://127.0.0.1:{server.server_port}", "tsk_x",
                            tmp_path / "s.json"))
    finally:
        server.shutdown()
        thread.join(5)
    line = _one_line(capsys.readouterr().err)
    assert code == ServiceNotFound.exit_code and "check --url" in line
