"""Materialise a stored session as a bundle directory on the worker's local disk.

The content-addressed data store is the only path the API and the workers share:
each stored file (``role`` = its path in the bundle) is copied out of
``objects/ab/cdef…`` into a private temporary folder, its SHA-256 checked on the
way, so the analysis reads exactly what was uploaded and a damaged store is reported
instead of analysed.
"""
from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.io.manifest import check_bundle_path
from app.ingest.storage import ObjectStore

_CHUNK_BYTES = 1 << 20


@dataclass(frozen=True)
class StoredEntry:
    """One file of a session as the database knows it."""

    role: str
    sha256: str
    size_bytes: int


def materialise_bundle(store: ObjectStore, entries: list[StoredEntry], dest_dir: Path) -> Path:
    """Copy ``entries`` out of ``store`` under ``dest_dir`` and return the bundle root.

    Raises :class:`InvalidRecording` naming every file that is missing from the store
    or whose content no longer matches its SHA-256 (no retry helps either).
    """
    if not any(e.role == "manifest.json" for e in entries):
        raise InvalidRecording(Problem("manifest.json", "the stored session has no manifest"))
    dest_dir.mkdir(parents=True, exist_ok=True)
    problems: list[Problem] = []
    for entry in entries:
        check_bundle_path(entry.role)
        target = dest_dir.joinpath(*PurePosixPath(entry.role).parts)
        target.parent.mkdir(parents=True, exist_ok=True)
        source = store.object_path(entry.sha256)
        if not source.is_file():
            problems.append(Problem(entry.role, "missing from the data store"))
            continue
        digest = hashlib.sha256()
        with open(source, "rb") as src, open(target, "wb") as out:
            while chunk := src.read(_CHUNK_BYTES):
                digest.update(chunk)
                out.write(chunk)
        if digest.hexdigest() != entry.sha256:
            problems.append(Problem(entry.role, "stored copy is damaged (SHA-256 differs)"))
    if problems:
        shutil.rmtree(dest_dir, ignore_errors=True)
        raise InvalidRecording(problems)
    return dest_dir
