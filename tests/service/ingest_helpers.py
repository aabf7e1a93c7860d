"""Helpers for the ingest tests: an app with tight upload limits, hostile archives,
a real uvicorn server on a random loopback port, and a TCP proxy that cuts a
connection once after a given number of bytes."""
from __future__ import annotations

import contextlib
import io
import socket
import tarfile
import threading
import time
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import urlsplit

import uvicorn
from fastapi import FastAPI
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.main import create_app
from app.models import Patient, RecordingSession, StoredFile
from app.store.scratch import is_process_lock
from tests.service.support import make_test_settings

#: Limits of the ingest test app: small enough to cross cheaply in tests.
LIMITS = dict(max_bundle_bytes=8 << 20, max_upload_bytes=64 << 20, max_entries=300,
              max_uncompressed_bytes=32 << 20, max_ratio=100.0)


def make_ingest_app(database_url: str, data_dir: Path, **overrides) -> FastAPI:
    return create_app(make_test_settings(database_url, data_dir, **(LIMITS | overrides)))


def row_counts(session: Session) -> dict[str, int]:
    """Rows of the tables an upload writes (audit events are append-only by design)."""
    return {model.__tablename__: session.scalar(select(func.count()).select_from(model))
            for model in (Patient, RecordingSession, StoredFile)}


def data_files(data_dir: Path, *, include_uploads: bool = False) -> list[str]:
    """Every regular file under the data folder (tus sidecars excluded unless asked; a
    running process's scratch lock, ``tmp/proc-*/.owner``, never)."""
    out = []
    for p in sorted(data_dir.rglob("*")):
        if is_process_lock(p):
            continue
        if p.is_file() and (include_uploads or "uploads" not in p.relative_to(data_dir).parts):
            out.append(p.relative_to(data_dir).as_posix())
    return out


def partial_patch(base: str, path: str, headers: dict, offset: int, data: bytes,
                  send: int) -> socket.socket:
    """A raw tus PATCH that announces ``len(data)`` bytes and sends only the first
    ``send`` of them, its socket left open (the caller drops it, or a process dies)."""
    u = urlsplit(base)
    sock = socket.create_connection((u.hostname, u.port))
    head = [f"PATCH {path} HTTP/1.1", f"Host: {u.hostname}:{u.port}",
            f"Content-Length: {len(data)}", f"Upload-Offset: {offset}",
            "Content-Type: application/offset+octet-stream", "Tus-Resumable: 1.0.0"]
    head += [f"{k}: {v}" for k, v in headers.items()]
    sock.sendall(("\r\n".join(head) + "\r\n\r\n").encode() + data[:send])
    return sock


# --------------------------------------------------------------------------- archives

def zip_bytes(entries: list[tuple[zipfile.ZipInfo | str, bytes]],
              compression: int = zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as zf:
        for info, data in entries:
            zf.writestr(info, data)
    return buf.getvalue()


def zip_symlink(name: str, target: str) -> tuple[zipfile.ZipInfo, bytes]:
    info = zipfile.ZipInfo(name)
    info.create_system = 3
    info.external_attr = 0o120777 << 16
    return info, target.encode()


def tar_bytes(members: list[tuple[tarfile.TarInfo, bytes | None]], gz: bool = False) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz" if gz else "w") as tf:
        for info, data in members:
            if data is not None:
                info.size = len(data)
                tf.addfile(info, io.BytesIO(data))
            else:
                tf.addfile(info)
    return buf.getvalue()


def tar_special(name: str, kind: bytes, linkname: str = "") -> tuple[tarfile.TarInfo, None]:
    info = tarfile.TarInfo(name)
    info.type = kind
    info.linkname = linkname
    return info, None


def add_to_zip(archive: bytes, entries: list[tuple[zipfile.ZipInfo | str, bytes]]) -> bytes:
    """A copy of a zip archive with extra entries appended."""
    buf = io.BytesIO(archive)
    with zipfile.ZipFile(buf, "a") as zf:
        for info, data in entries:
            zf.writestr(info, data)
    return buf.getvalue()


# --------------------------------------------------------------------------- live server

@contextmanager
def live_server(app: FastAPI, port: int = 0) -> Iterator[str]:
    """Serve ``app`` with uvicorn on 127.0.0.1:``port`` (0: a random one) in a thread;
    yields the base URL. A fixed port lets a test restart the server at the same URL."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", port))
    port = sock.getsockname()[1]
    config = uvicorn.Config(app, log_level="warning", lifespan="on", timeout_keep_alive=5)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=20)
        sock.close()


class _Proxy:
    """Forward 127.0.0.1:<port> to ``target_port``; subclasses decide in :meth:`_pipe`
    what each direction of a connection does with the bytes."""

    def __init__(self, target_port: int):
        self.target_port = target_port
        self._lock = threading.Lock()
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self._stop = False
        self._sockets: list[socket.socket] = []
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        self._listener.settimeout(0.2)
        while not self._stop:
            try:
                client, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.target_port))
            self._sockets += [client, upstream]
            threading.Thread(target=self._pipe, args=(client, upstream, True), daemon=True).start()
            threading.Thread(target=self._pipe, args=(upstream, client, False), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket, upstream: bool) -> None:
        raise NotImplementedError

    def close(self) -> None:
        """Stop accepting and drop every connection (the server sees its client gone)."""
        self._stop = True
        self._listener.close()
        self._thread.join(timeout=5)
        for s in self._sockets:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()


class CuttingProxy(_Proxy):
    """Forward 127.0.0.1:<port> to ``target``; once clients have sent more than
    ``cut_after_bytes`` in all, the connection carrying that byte is reset (once)."""

    def __init__(self, target_port: int, cut_after_bytes: int):
        self.cut_after_bytes = cut_after_bytes
        self.cuts = 0
        self.sent = 0
        super().__init__(target_port)

    def _pipe(self, src: socket.socket, dst: socket.socket, upstream: bool) -> None:
        try:
            while data := src.recv(1 << 16):
                if upstream:
                    with self._lock:
                        cut = self.cuts == 0 and self.sent + len(data) > self.cut_after_bytes
                        keep = self.cut_after_bytes - self.sent
                        self.sent += len(data)
                        if cut:
                            self.cuts += 1
                    if cut:
                        dst.sendall(data[:keep])
                        for s in (src, dst):  # shutdown wakes the other pipe's recv
                            s.shutdown(socket.SHUT_RDWR)
                            s.close()
                        return
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)


class HoldingProxy(_Proxy):
    """Forward until clients have sent ``hold_after`` bytes in all, then hold every
    connection open without forwarding (an upload stalled half-way) until closed."""

    def __init__(self, target_port: int, hold_after: int):
        self.hold_after, self.sent = hold_after, 0
        self.held = threading.Event()
        super().__init__(target_port)

    def _pipe(self, src: socket.socket, dst: socket.socket, upstream: bool) -> None:
        try:
            while data := src.recv(1 << 14):
                if upstream:
                    with self._lock:
                        room = self.hold_after - self.sent
                        self.sent += min(len(data), max(room, 0))
                    if room <= len(data):
                        dst.sendall(data[:max(room, 0)])
                        self.held.set()
                        while not self._stop:
                            time.sleep(0.05)
                        return
                dst.sendall(data)
        except OSError:
            pass


# --------------------------------------------------------------------------- valid bundles

def phantom_bundle_dir(out_dir: Path, station_id: str = "station-a-1",
                       external_id: str = "MRN-0042", seed: int = 0) -> Path:
    """A small valid bundle directory from the phantom (2 s, 160x90, with accelerometer)."""
    from app.analysis.phantom import SimulationParams, simulate_bundle

    result = simulate_bundle(out_dir, SimulationParams(
        seconds=2, width=160, height=90, blur_subframes=1, supersample=1, shake_s=0.5,
        station_id=station_id, patient_external_id=external_id, seed=seed))
    return result.bundle_dir


def copy_bundle(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def rehash(bundle_dir: Path, **manifest_changes) -> None:
    """Apply top-level manifest changes and recompute ``files`` (a consistent bundle)."""
    import json

    from app.analysis.io.bundle_writer import write_manifest_hashes

    manifest = json.loads((bundle_dir / "manifest.json").read_text())
    manifest.update(manifest_changes)
    write_manifest_hashes(bundle_dir, manifest)


def pack(bundle_dir: Path, fmt: str = "zip") -> bytes:
    from app.analysis.io.bundle_writer import archive_suffix, pack_bundle

    out = bundle_dir.parent / f"{bundle_dir.name}{archive_suffix(fmt)}"
    pack_bundle(bundle_dir, out, fmt)  # type: ignore[arg-type]
    return out.read_bytes()
