"""A real reverse proxy for tests and benchmarks: HAProxy (Debian's ``haproxy``) in front of
API replicas on loopback, spreading requests round-robin, with a health check that takes
a dead replica out within a second. It runs under ``timeout -k`` so that it never
outlives a crashed run."""
from __future__ import annotations

import socket
import subprocess
import time
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, proc: subprocess.Popen, log: Path, timeout_s: float = 60) -> None:
    """Until ``port`` accepts a connection; raises if ``proc`` exits first or time runs out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"exited {proc.returncode}: {log.read_text()[-3000:]}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"port {port} not up: {log.read_text()[-3000:]}")


def start_haproxy(root: Path, backends: dict[str, int], *, lifetime_s: float,
                  server_timeout_s: float = 60) -> tuple[subprocess.Popen, int]:
    """HAProxy on a free port in front of ``backends`` (name -> loopback port); the
    process (its own session) and the port. ``server_timeout_s``: the longest a replica
    may take to answer (the last PATCH of a large upload ingests the whole bundle)."""
    port = free_port()
    servers = "\n".join(f"    server {name} 127.0.0.1:{p} check inter 300ms fall 1 rise 2"
                        for name, p in backends.items())
    cfg = root / "haproxy.cfg"
    cfg.write_text(f"""
defaults
    mode http
    option http-server-close
    option redispatch
    retries 3
    timeout connect 2s
    # a health check may take this long on a loaded machine (a dead replica refuses the
    # connection at once, so it is still taken out within the 300 ms interval)
    timeout check 2s
    timeout client {server_timeout_s:.0f}s
    timeout server {server_timeout_s:.0f}s
frontend tremor
    bind 127.0.0.1:{port}
    default_backend api
backend api
    balance roundrobin
    option httpchk GET /api/v1/health
{servers}
""")
    log = root / "haproxy.log"
    with open(log, "ab") as out:
        proc = subprocess.Popen(["timeout", "-k", "5", str(lifetime_s), "haproxy", "-db",
                                 "-f", str(cfg)], stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    wait_port(port, proc, log)
    return proc, port
