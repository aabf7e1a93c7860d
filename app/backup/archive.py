"""``tremor backup DEST`` and ``tremor restore SRC``.

A backup is a folder::

    backup.json          format, time, schema revision, per table its rows and SHA-256
    db/<table>.jsonl     every row of every table, one JSON object a line
    objects/ab/cdef...   every stored object, named by its SHA-256 as in a local store

The objects come from the configured object store (:mod:`app.store`: the data folder,
or an S3 bucket) and go back into whichever store the restoring deployment configures,
so a backup also moves a deployment between a folder and a bucket. Uploads in progress
(``uploads``, ``upload_parts``) are not backed up: their parts are transient and a
station resumes with a new upload.

Consistency: every table is read in one snapshot transaction (``REPEATABLE READ`` on
PostgreSQL; one read transaction on SQLite), *then* the files are copied. A file is
stored before the row naming it commits and is never changed (its name is its
SHA-256), so every file the dump refers to is copied; files of sessions that commit
after the snapshot may be copied too, harmlessly. Each file is hashed while it is
copied and a mismatch aborts the backup. The backup is written to ``DEST.partial``
and renamed to ``DEST`` only when complete: nothing half-written carries the name.
Every folder of a backup is ``0700`` and every file ``0600`` (set explicitly, not left
to the umask): a backup holds every patient's data.

Restore verifies the whole backup first (table checksums, every file's SHA-256), then
loads every row into an empty database at the same schema revision in one
transaction and puts the files into the object store (verified on write); on any
error nothing is kept in the database.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy import Engine, Table, func, insert, select, text

from app.backup.check import CHUNK_BYTES, CheckReport, check_objects, object_files
from app.backup.rows import parse_lines, row_line
from app.models import Base
from app.store import CreatedObjects, ObjectStore, StoreError
from app.store.scratch import Scratch

#: A backup holds every patient's data: readable by its owner only, whatever the umask.
DIR_MODE, FILE_MODE = 0o700, 0o600

FORMAT = "tremor-backup"
FORMAT_VERSION = 1
MANIFEST = "backup.json"
#: Rows inserted per statement on restore.
INSERT_BATCH = 500
#: Tables of transient state, not backed up (an upload in progress is resumed anew).
TRANSIENT_TABLES = frozenset({"uploads", "upload_parts"})


class BackupError(Exception):
    """The backup or restore cannot proceed (the message says why)."""


@dataclass(frozen=True)
class Summary:
    tables: dict[str, int]
    objects: int
    bytes: int


def _private_dir(path: Path) -> None:
    """Make the folder ``path`` (and missing parents inside the backup) ``0700``."""
    path.mkdir(mode=DIR_MODE, parents=True, exist_ok=True)
    os.chmod(path, DIR_MODE)  # mkdir's mode is masked by the umask


def _private_opener(path: str, flags: int) -> int:
    """``open(..., opener=)`` creating the new file ``0600`` (never more, whatever the umask)."""
    return os.open(path, flags | os.O_EXCL, FILE_MODE)


def _revision(connection) -> str | None:
    return connection.execute(text("SELECT version_num FROM alembic_version")).scalar()


def _tables() -> list[Table]:
    return [t for t in Base.metadata.sorted_tables if t.name not in TRANSIENT_TABLES]


def _dump_tables(engine: Engine, db_dir: Path) -> tuple[str | None, dict[str, dict]]:
    tables: dict[str, dict] = {}
    options = {} if engine.dialect.name == "sqlite" else {"isolation_level": "REPEATABLE READ"}
    with engine.connect().execution_options(**options) as connection, connection.begin():
        revision = _revision(connection)
        for table in _tables():
            digest, rows = hashlib.sha256(), 0
            key = [c for c in table.primary_key.columns] or list(table.columns)
            result = connection.execution_options(stream_results=True).execute(
                select(table).order_by(*key))
            with open(db_dir / f"{table.name}.jsonl", "w", encoding="utf-8",
                      opener=_private_opener) as out:
                for row in result.mappings():
                    line = row_line(row)
                    out.write(line)
                    digest.update(line.encode("utf-8"))
                    rows += 1
            tables[table.name] = {"rows": rows, "sha256": digest.hexdigest()}
    return revision, tables


def _copy_verified(src: Path, dst: Path, expected: str) -> int:
    """Copy ``src`` to the new file ``dst`` hashing as it goes; the bytes copied."""
    digest, size = hashlib.sha256(), 0
    with open(src, "rb") as f, open(dst, "xb") as out:
        while chunk := f.read(CHUNK_BYTES):
            digest.update(chunk)
            out.write(chunk)
            size += len(chunk)
        out.flush()
        os.fsync(out.fileno())
    if digest.hexdigest() != expected:
        dst.unlink()
        raise BackupError(f"object {expected} has SHA-256 {digest.hexdigest()}: the backup is "
                          "damaged")
    return size


def _objects_from_store(store: ObjectStore, dst_dir: Path) -> tuple[int, int]:
    """Every object of ``store`` into ``dst_dir/ab/cdef…``, each verified on read."""
    count = total = 0
    for name, _ in store.objects():
        target = dst_dir / name[:2] / name[2:]
        _private_dir(target.parent)
        try:
            total += store.get_file(name, target, mode=FILE_MODE)
        except StoreError as exc:
            raise BackupError(f"{exc} (run `tremor check`)") from exc
        count += 1
    return count, total


def _objects_into_store(src_dir: Path, store: ObjectStore, scratch: Scratch
                        ) -> tuple[int, int]:
    """Every object of the backup folder ``src_dir`` into ``store`` (those it lacks)."""
    count = total = 0
    for name, path in object_files(src_dir):
        if store.exists(name):
            continue
        staged = scratch.new_file_path(".restore")
        try:
            size = _copy_verified(path, staged, name)
            store.put_file(staged, name, CreatedObjects(), hashed=True)
        finally:
            staged.unlink(missing_ok=True)
        total += size
        count += 1
    return count, total


def backup(engine: Engine, store: ObjectStore, dest: Path) -> Summary:
    """Write a backup of the database behind ``engine`` and of the objects in ``store``."""
    dest = Path(dest)
    if dest.exists():
        raise BackupError(f"{dest} exists: a backup goes to a new folder")
    partial = dest.with_name(dest.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)
    _private_dir(partial)
    _private_dir(partial / "db")
    _private_dir(partial / "objects")
    try:
        revision, tables = _dump_tables(engine, partial / "db")
        count, total = _objects_from_store(store, partial / "objects")
        manifest = {"format": FORMAT, "format_version": FORMAT_VERSION,
                    "created_at": datetime.now(UTC).isoformat(), "schema_revision": revision,
                    "tables": tables, "objects": {"count": count, "bytes": total}}
        with open(partial / MANIFEST, "w", encoding="utf-8", opener=_private_opener) as out:
            out.write(json.dumps(manifest, indent=2) + "\n")
        partial.rename(dest)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return Summary({k: v["rows"] for k, v in tables.items()}, count, total)


def _lines(path: Path) -> Iterator[str]:
    with open(path, encoding="utf-8") as f:
        yield from f


def verify_backup(src: Path) -> dict:
    """The backup's manifest once every table file and object is verified."""
    try:
        manifest = json.loads((src / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BackupError(f"{src} is not a backup: {exc}") from exc
    if manifest.get("format") != FORMAT or manifest.get("format_version") != FORMAT_VERSION:
        raise BackupError(f"{src}: unknown backup format")
    for name, meta in manifest["tables"].items():
        digest = hashlib.sha256()
        for line in _lines(src / "db" / f"{name}.jsonl"):
            digest.update(line.encode("utf-8"))
        if digest.hexdigest() != meta["sha256"]:
            raise BackupError(f"{src}/db/{name}.jsonl does not match its checksum")
    report = CheckReport()
    check_objects(src / "objects", report)
    if not report.ok or report.objects != manifest["objects"]["count"]:
        raise BackupError(f"{src}/objects is damaged: "
                          + "; ".join(report.problems[:5] or ["object count differs"]))
    return manifest


def _reset_sequences(connection, tables: list[Table]) -> None:
    """PostgreSQL: move each serial primary key's sequence past the restored ids."""
    if connection.dialect.name != "postgresql":
        return
    for table in tables:
        for column in table.primary_key.columns:
            if column.autoincrement is True or (column.type.python_type is int
                                                and column.autoincrement == "auto"):
                sequence = connection.execute(text("SELECT pg_get_serial_sequence(:t, :c)"),
                                              {"t": table.name, "c": column.name}).scalar()
                if sequence:
                    connection.execute(text(
                        f"SELECT setval('{sequence}', COALESCE((SELECT MAX({column.name}) "
                        f"FROM {table.name}), 0) + 1, false)"))


def _load(connection, src: Path) -> dict[str, int]:
    loaded: dict[str, int] = {}
    for table in _tables():
        rows = 0
        batch: list[dict] = []
        for row in parse_lines(table, _lines(src / "db" / f"{table.name}.jsonl")):
            batch.append(row)
            if len(batch) >= INSERT_BATCH:
                connection.execute(insert(table), batch)
                rows, batch = rows + len(batch), []
        if batch:
            connection.execute(insert(table), batch)
            rows += len(batch)
        loaded[table.name] = rows
    _reset_sequences(connection, list(Base.metadata.sorted_tables))
    return loaded


def restore(engine: Engine, store: ObjectStore, src: Path, scratch: Scratch) -> Summary:
    """Load the backup ``src`` into the empty, migrated database and ``store``."""
    src = Path(src)
    manifest = verify_backup(src)
    with engine.begin() as connection:
        revision = _revision(connection)
        if revision != manifest["schema_revision"]:
            raise BackupError(f"the database is at schema revision {revision}, the backup at "
                              f"{manifest['schema_revision']}: restore into a database "
                              "migrated to the backup's revision")
        for table in Base.metadata.sorted_tables:
            if connection.execute(select(func.count()).select_from(table)).scalar():
                raise BackupError(f"the database is not empty (table {table.name} has rows): "
                                  "restore into a new database")
        count, total = _objects_into_store(src / "objects", store, scratch)
        loaded = _load(connection, src)
    expected = {k: v["rows"] for k, v in manifest["tables"].items()}
    if loaded != expected:
        raise BackupError(f"restored rows {loaded} differ from the backup's {expected}")
    return Summary(loaded, count, total)
