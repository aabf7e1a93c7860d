"""The embedded default: objects and upload parts as files under ``TREMOR_DATA_DIR``.

Layout::

    <data>/objects/ab/cdef...        one file per distinct SHA-256
    <data>/uploads/<id>/<offset>-…   the parts of a resumable upload in progress
    <data>/tmp/                      this host's scratch (see :mod:`app.store.scratch`)

Everything lives on one filesystem, so that a scratch file whose SHA-256 the ingest has
just computed while writing it becomes an object by a hard link, never a copy (the bytes
linked are the bytes hashed: that is the write's verification; a file nobody hashed
yet is read and hashed first). An object appears
atomically: its file is fsynced, hard-linked to its final name (``os.link`` fails if
the name exists, which is how a request knows whether *it* created the object;
``os.replace`` where the filesystem has no hard links), then the folder is fsynced.
Reads are verified by :func:`~app.store.base.verified_chunks`.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

from app.store.base import (
    CHUNK_BYTES,
    CreatedObjects,
    DamagedObject,
    MissingObject,
    ObjectStore,
    PartStream,
    StoreMisconfigured,
    check_name,
    object_key,
    part_prefix,
)


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _file_chunks(path: Path) -> Iterator[bytes]:
    with open(path, "rb") as f:
        while chunk := f.read(CHUNK_BYTES):
            yield chunk


class LocalStore(ObjectStore):
    """Objects and upload parts in a local folder."""

    keeps_scratch_files = True

    def __init__(self, data_dir: Path | str):
        self.data_dir = Path(data_dir)
        self.objects_dir = self.data_dir / "objects"
        self.uploads_dir = self.data_dir / "uploads"
        for d in (self.objects_dir, self.uploads_dir):
            d.mkdir(parents=True, exist_ok=True, mode=0o700)
        self.description = f"folder {self.data_dir}"

    def object_path(self, sha256: str) -> Path:
        """``objects/ab/cdef…`` for a lowercase hex SHA-256."""
        return self.data_dir / object_key(sha256)

    def exists(self, sha256: str) -> bool:
        return self.object_path(sha256).is_file()

    def put_file(self, src: Path, sha256: str, created: CreatedObjects, *,
                 hashed: bool = False) -> bool:
        dest = self.object_path(sha256)
        if dest.exists():
            src.unlink()
            return False
        if not hashed:
            digest = hashlib.sha256()
            for chunk in _file_chunks(src):
                digest.update(chunk)
            if digest.hexdigest() != sha256:
                src.unlink()
                raise DamagedObject(f"{src} does not hash to {sha256}: not stored")
        dest.parent.mkdir(parents=True, exist_ok=True)
        _fsync_file(src)
        try:
            os.link(src, dest)
        except FileExistsError:  # another request stored it a moment ago
            src.unlink()
            return False
        except OSError:  # no hard links here (or another filesystem): a rename or a copy
            try:
                os.replace(src, dest)
            except OSError:
                shutil.copyfile(src, dest)
                src.unlink()
        else:
            src.unlink()
        created.names.append(sha256)
        fsync_dir(dest.parent)
        return True

    def chunks(self, sha256: str) -> Iterator[bytes]:
        path = self.object_path(sha256)
        if not path.is_file():
            raise MissingObject(f"object {sha256} is missing from the store")
        return _file_chunks(path)

    def objects(self) -> Iterator[tuple[str, int]]:
        """Every well-named object file; :meth:`stray_files` names the others."""
        for folder in sorted(self.objects_dir.iterdir()):
            if not folder.is_dir():
                continue
            for path in sorted(folder.iterdir()):
                name = folder.name + path.name
                try:
                    check_name(name)
                except ValueError:
                    continue
                if len(folder.name) == 2 and path.is_file():
                    yield name, path.stat().st_size

    def stray_files(self) -> list[str]:
        """Files under ``objects/`` that are not named as an object."""
        stray = []
        for path in sorted(self.objects_dir.rglob("*")):
            if path.is_dir():
                continue
            rel = path.relative_to(self.objects_dir)
            name = "".join(rel.parts)
            try:
                check_name(name)
                ok = len(rel.parts) == 2 and len(rel.parts[0]) == 2
            except ValueError:
                ok = False
            if not ok:
                stray.append(f"objects/{rel.as_posix()}")
        return stray

    def delete(self, sha256: str) -> None:
        self.object_path(sha256).unlink(missing_ok=True)

    # -- upload parts --------------------------------------------------------------------
    def _part_path(self, key: str) -> Path:
        if not key.startswith("uploads/") or ".." in key.split("/"):
            raise ValueError(f"not an upload part key: {key!r}")
        return self.data_dir / key

    def put_part(self, key: str, data: bytes | bytearray | memoryview, sha256: str) -> None:
        # ``sha256`` was computed by this process from these very bytes: hashing them
        # again here would check nothing. The part is verified when it is read back
        # (the upload's assembly hashes every part against its recorded digest).
        path = self._part_path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}")
        try:
            with open(tmp, "xb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def open_part(self, key: str, size: int, sha256: str) -> PartStream:
        # Trusted as put_part trusts: the caller hashes the same bytes as they arrive.
        path = self._part_path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        return _LocalPartStream(path, size)

    def part_chunks(self, key: str) -> Iterator[bytes]:
        path = self._part_path(key)
        if not path.is_file():
            raise MissingObject(f"upload part {key} is missing from the store")
        return _file_chunks(path)

    def delete_parts(self, upload_id: str) -> None:
        shutil.rmtree(self.data_dir / part_prefix(upload_id), ignore_errors=True)

    def upload_ids(self) -> list[str]:
        """The uploads that have parts here (for the expiry sweep)."""
        return sorted(p.name for p in self.uploads_dir.iterdir() if p.is_dir())

    def check(self) -> None:
        probe = self.data_dir / f".probe-{uuid.uuid4().hex}"
        try:
            probe.write_bytes(b"probe")
            if probe.read_bytes() != b"probe":
                raise DamagedObject(f"{probe} does not read back what was written")
        except OSError as exc:
            raise StoreMisconfigured(f"the data folder {self.data_dir} is not writable: "
                                     f"{exc.strerror or exc}") from exc
        finally:
            probe.unlink(missing_ok=True)


class _LocalPartStream(PartStream):
    """A part written to a hidden temporary file, renamed to its key once complete."""

    def __init__(self, path: Path, size: int):
        self.path, self.size, self.written = path, size, 0
        self.tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}")
        self.file = open(self.tmp, "xb")  # noqa: SIM115 - closed by close() or abort()

    def write(self, data: bytes | memoryview) -> None:
        self.file.write(data)
        self.written += len(data)

    def close(self) -> None:
        try:
            if self.written != self.size:
                raise DamagedObject(f"upload part {self.path.name}: {self.written} of "
                                    f"{self.size} bytes written")
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        self.file.close()
        self.tmp.unlink(missing_ok=True)
