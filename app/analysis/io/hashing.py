"""SHA-256 of files, streamed: the one digest helper of readers, writers, ingest and client."""
from __future__ import annotations

import hashlib
from pathlib import Path

CHUNK_BYTES = 1 << 20


def sha256_file(path: Path, chunk_bytes: int = CHUNK_BYTES) -> str:
    """Lowercase hex SHA-256 of a file, read in ``chunk_bytes`` chunks into one reused
    buffer (never the whole file in memory, no allocation per chunk)."""
    digest = hashlib.sha256()
    with open(path, "rb", buffering=0) as handle:
        buf = bytearray(chunk_bytes)
        view = memoryview(buf)
        while n := handle.readinto(buf):
            digest.update(view[:n])
    return digest.hexdigest()
