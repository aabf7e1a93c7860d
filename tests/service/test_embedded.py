"""The embedded default: `tremor serve` with no configuration boots and lets one log in."""
from __future__ import annotations

import os
import re
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from app.core.config import get_settings
from app.embedded import prepare_embedded
from app.main import create_app


@pytest.fixture
def unconfigured(monkeypatch: pytest.MonkeyPatch):
    """No TREMOR_* variable; the process-wide settings are rebuilt before and after."""
    for name in list(os.environ):
        if name.startswith("TREMOR_"):
            monkeypatch.delenv(name)
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def _login(client, email: str, password: str) -> str:
    response = client.post("/api/v1/auth/token", data={"username": email, "password": password})
    assert response.status_code == 200, response.text
    return response.json()["access_token"]


def test_first_start_creates_demo_principals(tmp_path: Path, unconfigured) -> None:
    setup = prepare_embedded(tmp_path / "var")
    creds = setup.credentials
    assert creds is not None
    assert setup.settings.database_url == f"sqlite:///{tmp_path / 'var' / 'tremor.db'}"
    assert setup.settings.broker_url is None and setup.settings.env == "development"
    assert setup.settings.secret_key.get_secret_value() != "changethis-development-only"
    assert stat.S_IMODE(setup.credentials_path.stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "var").stat().st_mode) == 0o700
    assert creds.station_key in setup.credentials_path.read_text()

    with TestClient(create_app(setup.settings)) as client:
        token = _login(client, creds.clinician_email, creds.clinician_password)
        me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"}).json()
        assert (me["role"], me["site_name"]) == ("clinician", "Demo clinic")
        admin = _login(client, creds.admin_email, creds.admin_password)
        assert client.get("/api/v1/admin/users",
                          headers={"Authorization": f"Bearer {admin}"}).status_code == 200
        station = client.get("/api/v1/auth/me",
                             headers={"Authorization": f"Bearer {creds.station_key}"}).json()
        assert station["name"] == "demo-station"

    again = prepare_embedded(tmp_path / "var")
    assert again.credentials is None  # printed once; the file still holds them
    assert again.settings.secret_key == setup.settings.secret_key  # tokens survive restarts
    assert creds.admin_password in again.credentials_path.read_text()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow  # 6.7 s on the idle machine (fast tier: under 1 s a test)
def test_tremor_serve_boots_with_no_configuration(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TREMOR_")}
    port = _free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port)], cwd=tmp_path, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 90  # generous: a loaded CI machine imports slowly
        while True:
            try:
                health = httpx.get(f"{base}/api/v1/health", timeout=2)
                break
            except httpx.TransportError:
                if process.poll() is not None or time.monotonic() > deadline:
                    output = process.stdout.read() if process.poll() is not None else ""
                    pytest.fail(f"tremor serve did not come up (rc={process.poll()}): {output}")
                time.sleep(0.3)
        assert health.json() == {"status": "ok", "database": "ok", "broker": "in-process"}
        text = (tmp_path / "var" / "credentials.txt").read_text()
        email, password = re.search(r"clinician\s+(\S+)\s+password: (\S+)", text).groups()
        with httpx.Client(base_url=base, timeout=10) as client:
            token = _login(client, email, password)
            me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
            assert me.json()["role"] == "clinician"
    finally:
        process.terminate()
        try:
            output, _ = process.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            output, _ = process.communicate()
    assert password in output  # printed once at start-up
    assert (tmp_path / "var" / "tremor.db").is_file()


@pytest.mark.slow  # 1.2 s on the idle machine (fast tier: under 1 s a test)
def test_tremor_serve_on_a_taken_port_says_so_before_seeding(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TREMOR_")}
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        started = time.monotonic()
        result = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--port", str(port)],
                                cwd=tmp_path, env=env, capture_output=True, text=True,
                                timeout=60)
        elapsed_s = time.monotonic() - started
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and f"port {port}" in lines[0] and "--port" in lines[0]
    assert "password" not in result.stdout and not (tmp_path / "var").exists()  # not seeded
    assert elapsed_s < 30


@pytest.mark.parametrize("env", ["production", "test"])
@pytest.mark.slow  # 3.0 s on the idle machine (fast tier: under 1 s a test)
def test_embedded_default_refuses_anything_but_development(tmp_path: Path, unconfigured,
                                                           monkeypatch, env: str) -> None:
    """The filed probe: TREMOR_ENV=production without a database URL ran as development,
    created demo accounts and printed them."""
    from app.embedded import NotDevelopment

    monkeypatch.setenv("TREMOR_ENV", env)
    with pytest.raises(NotDevelopment, match="development only"):
        prepare_embedded(tmp_path / "var")
    assert not (tmp_path / "var").exists()
    result = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--var-dir",
                             str(tmp_path / "var"), "--port", str(_free_port())],
                            capture_output=True,
                            text=True, timeout=120, env={**os.environ, "TREMOR_ENV": env})
    assert result.returncode == 2 and "refusing to start" in result.stderr
    assert "password" not in result.stdout


def test_embedded_default_never_uses_the_public_secret(tmp_path: Path, unconfigured,
                                                       monkeypatch) -> None:
    import jwt

    from app.core.config import DEFAULT_SECRET_KEY

    monkeypatch.setenv("TREMOR_SECRET_KEY", DEFAULT_SECRET_KEY)
    setup = prepare_embedded(tmp_path / "var")
    assert setup.settings.secret_key.get_secret_value() != DEFAULT_SECRET_KEY
    with TestClient(create_app(setup.settings)) as client:
        token = _login(client, setup.credentials.admin_email, setup.credentials.admin_password)
        claims = jwt.decode(token, options={"verify_signature": False})
        forged = jwt.encode(claims, DEFAULT_SECRET_KEY, algorithm="HS256")
        assert client.get("/api/v1/auth/me",
                          headers={"Authorization": f"Bearer {forged}"}).status_code == 401


@pytest.mark.parametrize("env", ["production", "test"])
def test_only_development_accepts_the_public_secret(env: str) -> None:
    from app.core.config import DEFAULT_SECRET_KEY, Settings

    with pytest.raises(ValueError, match="development default"):
        Settings(env=env, secret_key=DEFAULT_SECRET_KEY)
