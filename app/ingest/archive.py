"""Archive safety checks and streaming extraction for bundle uploads (zip, tar, tar.gz).

An uploaded archive is untrusted. :func:`extract_archive` refuses, entry by entry and
with the entry's name in each :class:`~app.analysis.errors.Problem`:

* absolute paths, ``..`` components and backslashes (the bundle contract's path rule);
* symbolic links, hard links, device, fifo, socket and other special entries;
* duplicate entries and encrypted zip entries;
* more entries than :attr:`ArchiveLimits.max_entries`;
* more uncompressed bytes than :attr:`ArchiveLimits.max_total_bytes`;
* a compression ratio (uncompressed / compressed) above :attr:`ArchiveLimits.max_ratio`
  (100 by default): a decompression bomb.

Nothing is decompressed before the declared sizes have passed the limits; for zip the
central directory is checked whole before any byte is written, for tar the headers are
checked as the stream goes. Sizes that cannot be known in advance (tar.gz) are enforced
while decompressing, so a bomb stops after at most one chunk past the bound. Data is
copied in bounded chunks (stored zip entries and plain tar members with
``os.copy_file_range``, in the kernel), so memory stays flat whatever the archive size.
A tar or tar.gz can also be extracted as it is read from a stream
(:func:`extract_tar_stream`: an upload's parts read from the object store), with no
archive file on disk.
Each file's SHA-256 comes out of the extraction when it costs no extra read: members
that pass through Python (decompressed) are hashed as they are written
(:attr:`ExtractedFile.sha256`); members copied in the kernel are hashed by the bundle
check that reads them next.

Extraction writes only regular files and directories under ``dest`` and never
follows a link (none is ever created). When problems are returned, the caller must
discard ``dest`` as a whole.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import stat
import struct
import tarfile
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Literal, Protocol, cast

from app.analysis.errors import Problem
from app.analysis.io.manifest import check_bundle_path
from app.ingest.tarcount import count_members

ArchiveFormat = Literal["zip", "tar", "tar.gz"]

CHUNK_BYTES = 1 << 20
"""Copy buffer: the most archive data held in memory at once."""

RATIO_FLOOR_BYTES = 1 << 20
"""Below this many uncompressed bytes the compression ratio is not judged: tiny
files (a JSON of zeros, an empty CSV) compress well without being bombs."""

_ZIP_LOCAL_HEADER = struct.Struct("<4s5H3L2H")  # signature .. extra field length
_ZIP_LOCAL_MAGIC = b"PK\x03\x04"


@dataclass(frozen=True)
class ArchiveLimits:
    """Bounds an archive must respect; the defaults suit a 30 s Kinect session with depth."""

    max_entries: int = 20_000
    max_total_bytes: int = 8 << 30
    max_ratio: float = 100.0

    def __post_init__(self) -> None:
        if self.max_entries < 1:
            raise ValueError(f"max_entries must be >= 1, got {self.max_entries}")
        if self.max_total_bytes < 1:
            raise ValueError(f"max_total_bytes must be >= 1, got {self.max_total_bytes}")
        if self.max_ratio <= 1:
            raise ValueError(f"max_ratio must be > 1, got {self.max_ratio}")


@dataclass(frozen=True)
class ExtractedFile:
    """A regular file written under the extraction root: its bundle path and size in bytes.

    ``sha256`` is the hex digest of the bytes written when they were hashed as they
    were decompressed; ``None`` otherwise.
    """

    path: str
    size: int
    sha256: str | None = None


@dataclass
class Extraction:
    """What :func:`extract_archive` did: the format, the files written, the problems."""

    format: ArchiveFormat | None
    files: list[ExtractedFile] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def total_bytes(self) -> int:
        return sum(f.size for f in self.files)


class _Abort(Exception):
    """A limit was crossed: stop reading the archive (the problem is already recorded)."""


#: Leading bytes :func:`detect_format_of` needs (a tar header's ``ustar`` magic ends at 262).
FORMAT_HEAD_BYTES = 512


def detect_format(path: Path) -> ArchiveFormat | None:
    """The archive format from its leading bytes (not its name), or ``None``."""
    with open(path, "rb") as f:
        return detect_format_of(f.read(FORMAT_HEAD_BYTES))


def detect_format_of(head: bytes) -> ArchiveFormat | None:
    """The archive format from its first :data:`FORMAT_HEAD_BYTES` bytes, or ``None``."""
    if head[:4] in (_ZIP_LOCAL_MAGIC, b"PK\x05\x06"):
        return "zip"
    if head[:2] == b"\x1f\x8b":
        return "tar.gz"
    if len(head) >= 262 and head[257:262] == b"ustar":
        return "tar"
    return None


def normalise_entry_name(raw: str) -> str:
    """Strip the ``./`` prefixes and trailing ``/`` that archivers add; nothing else."""
    name = raw
    while name.startswith("./"):
        name = name[2:]
    return name.rstrip("/")


def entry_name_problem(raw: str) -> str | None:
    """Why an entry name is not a valid bundle path, or ``None`` when it is."""
    if "\x00" in raw:
        return "entry name contains a NUL byte"
    name = normalise_entry_name(raw)
    if raw.startswith(("/", "\\")) or (len(raw) > 1 and raw[1] == ":"):
        return "absolute path: every entry must be relative to the bundle root"
    try:
        check_bundle_path(name)
    except ValueError as exc:
        return f"invalid path: {exc}"
    if any(part in ("", ".") for part in name.split("/")):
        return "invalid path: empty or '.' path component"
    return None


class _Extractor:
    """Shared bookkeeping: entry count, total bytes, ratio, duplicates, safe file creation."""

    def __init__(self, dest: Path, limits: ArchiveLimits, compressed_bytes: int):
        self.dest = dest.resolve()
        self.limits = limits
        self.compressed_bytes = max(compressed_bytes, 1)
        self.result: Extraction
        self.entries = 0
        self.declared_bytes = 0
        self.seen: set[str] = set()
        self.dirs: set[str] = set()

    def problem(self, path: str, message: str) -> None:
        self.result.problems.append(Problem(path, message))

    def count_entry(self) -> None:
        self.entries += 1
        if self.entries > self.limits.max_entries:
            self.problem("", f"archive has more than {self.limits.max_entries} entries "
                             f"(limit max_entries={self.limits.max_entries})")
            raise _Abort

    def check_name(self, raw: str, is_dir: bool) -> str | None:
        """Validate a name; return the normalised bundle path or ``None`` (problem recorded)."""
        why = entry_name_problem(raw)
        if why is not None:
            self.problem(raw, why)
            return None
        name = normalise_entry_name(raw)
        if name in self.seen or (not is_dir and name in self.dirs):
            self.problem(name, "duplicate entry: the archive holds this path more than once")
            return None
        parents = name.split("/")[:-1]
        for i in range(1, len(parents) + 1):
            if "/".join(parents[:i]) in self.seen:
                self.problem(name, "entry lies under a path that is a file in the archive")
                return None
        (self.dirs if is_dir else self.seen).add(name)
        if not is_dir:
            self.dirs.update("/".join(parents[:i]) for i in range(1, len(parents) + 1))
        return name

    def declare(self, name: str, size: int, compressed: int | None) -> bool:
        """Check a file's declared size (and its compressed size when known) before copying."""
        self.declared_bytes += size
        if self.declared_bytes > self.limits.max_total_bytes:
            self.problem(name, f"total uncompressed size exceeds the limit of "
                               f"{self.limits.max_total_bytes} bytes (max_total_bytes)")
            raise _Abort
        return compressed is None or self._ratio_ok(name, size, compressed)

    def _ratio_ok(self, name: str, uncompressed: int, compressed: int) -> bool:
        """False (problem recorded) when the bytes look like a decompression bomb."""
        if uncompressed > RATIO_FLOOR_BYTES:
            ratio = uncompressed / max(compressed, 1)
            if ratio > self.limits.max_ratio:
                self.problem(name, f"compression ratio {ratio:.0f} exceeds "
                                   f"{self.limits.max_ratio:.0f}: refusing a possible "
                                   "decompression bomb")
                return False
        return True

    def check_stream_ratio(self, name: str, uncompressed: int, compressed: int) -> None:
        """Running ratio of a stream whose sizes are only known while it decompresses."""
        if not self._ratio_ok(name, uncompressed, compressed):
            raise _Abort

    def target(self, name: str) -> Path:
        path = (self.dest / name).resolve()
        if self.dest not in path.parents:  # defence in depth; names are already checked
            raise ValueError(f"{name!r} resolves outside the extraction root")
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def open_target(self, name: str) -> int:
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
        return os.open(self.target(name), flags, 0o600)


def _special_kind_tar(member: tarfile.TarInfo) -> str | None:
    if member.issym():
        return f"symbolic link (to {member.linkname!r}): links are not allowed in a bundle"
    if member.islnk():
        return f"hard link (to {member.linkname!r}): links are not allowed in a bundle"
    if member.ischr() or member.isblk():
        return "device entry: only regular files and directories are allowed"
    if member.isfifo():
        return "fifo entry: only regular files and directories are allowed"
    if not (member.isreg() or member.isdir()):
        return f"unsupported tar entry type {member.type!r}: only regular files and directories"
    return None


def _special_kind_zip(info: zipfile.ZipInfo) -> str | None:
    mode = info.external_attr >> 16
    if info.create_system == 3 and mode:  # Unix attributes present
        if stat.S_ISLNK(mode):
            return "symbolic link: links are not allowed in a bundle"
        if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
            return "device entry: only regular files and directories are allowed"
        if stat.S_ISFIFO(mode):
            return "fifo entry: only regular files and directories are allowed"
        if stat.S_ISSOCK(mode):
            return "socket entry: only regular files and directories are allowed"
    if info.flag_bits & 0x1:
        return "encrypted entry: bundles must not be encrypted"
    return None


def _copy_range(src_fd: int, dst_fd: int, offset: int, size: int) -> None:
    """Copy ``size`` bytes at ``offset`` of ``src_fd`` in the kernel (read/write fallback)."""
    done = 0
    while done < size:
        n = min(size - done, 1 << 30)
        try:
            got = os.copy_file_range(src_fd, dst_fd, n, offset + done)
        except OSError:
            got = 0
        if got == 0:  # unsupported filesystem or short source: plain copy
            os.lseek(src_fd, offset + done, os.SEEK_SET)
            buf = os.read(src_fd, min(size - done, CHUNK_BYTES))
            if not buf:
                raise EOFError(f"archive ends {size - done} bytes before the entry does")
            got = os.write(dst_fd, buf)
        done += got


def _write_all(fd: int, data: bytes, digest: hashlib._Hash | None = None) -> None:
    """Write all of ``data`` (and feed it to ``digest``: the bytes as written)."""
    if digest is not None:
        digest.update(data)
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _zip_entry_count(f: BinaryIO) -> int | None:
    """Entry count from the end-of-central-directory record, read before ``ZipFile``
    loads the whole directory into memory (``None`` when it cannot be read)."""
    try:
        endrec = zipfile._EndRecData(f)  # type: ignore[attr-defined]
    except (OSError, AttributeError):
        return None
    if not endrec:
        return None
    return int(endrec[zipfile._ECD_ENTRIES_TOTAL])  # type: ignore[attr-defined]


_ZIP_METHODS = (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA)


def _refuse_too_many_zip_entries(raw: BinaryIO, ex: _Extractor) -> None:
    """Abort before reading a zip whose central directory counts too many entries."""
    count = _zip_entry_count(raw)
    if count is not None and count > ex.limits.max_entries:
        ex.problem("", f"archive has {count} entries, above the limit of "
                       f"{ex.limits.max_entries} (max_entries)")
        raise _Abort


def _zip_plan(zf: zipfile.ZipFile, ex: _Extractor) -> list[tuple[str, zipfile.ZipInfo]]:
    """Phase 1: every header checked, nothing written; the regular files to copy."""
    plan: list[tuple[str, zipfile.ZipInfo]] = []
    for info in zf.infolist():
        ex.count_entry()
        special = _special_kind_zip(info)
        if special:
            ex.problem(info.filename, special)
            continue
        name = ex.check_name(info.filename, info.is_dir())
        if name is None or info.is_dir():
            continue
        if info.compress_type not in _ZIP_METHODS:
            ex.problem(name, f"unsupported zip compression method {info.compress_type}")
            continue
        if ex.declare(name, info.file_size, info.compress_size):
            plan.append((name, info))
    if not any("compression ratio" in p.message for p in ex.result.problems):
        # many small entries, each under the floor, can still make a bomb together
        ex.check_stream_ratio("", ex.declared_bytes, ex.compressed_bytes)
    return plan


def _copy_zip_entry(raw: BinaryIO, zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str,
                    fd: int, ex: _Extractor) -> str | None:
    """Phase 2, one entry: a large stored file copied as a byte range of the archive
    (hashed later), any other decompressed and hashed on the way (its SHA-256)."""
    if info.compress_type == zipfile.ZIP_STORED and info.file_size > CHUNK_BYTES:
        raw.seek(info.header_offset)
        header = _ZIP_LOCAL_HEADER.unpack(raw.read(_ZIP_LOCAL_HEADER.size))
        if header[0] != _ZIP_LOCAL_MAGIC:
            ex.problem(name, "corrupt zip: bad local file header")
            raise _Abort
        data_at = info.header_offset + _ZIP_LOCAL_HEADER.size + header[9] + header[10]
        _copy_range(raw.fileno(), fd, data_at, info.file_size)
        return None
    digest = hashlib.sha256()
    with zf.open(info) as src:
        while chunk := src.read(CHUNK_BYTES):
            _write_all(fd, chunk, digest)
    return digest.hexdigest()


def _extract_zip(path: Path, ex: _Extractor) -> None:
    with open(path, "rb") as raw:
        _refuse_too_many_zip_entries(raw, ex)
        try:
            zf = zipfile.ZipFile(raw)
        except (zipfile.BadZipFile, OSError, ValueError) as exc:
            ex.problem("", f"not a readable zip archive: {exc}")
            raise _Abort from None
        with zf:
            plan = _zip_plan(zf, ex)
            if ex.result.problems:
                return
            for name, info in plan:
                fd = ex.open_target(name)
                try:
                    sha256 = _copy_zip_entry(raw, zf, info, name, fd, ex)
                except (zipfile.BadZipFile, EOFError, NotImplementedError, RuntimeError) as exc:
                    ex.problem(name, f"corrupt zip entry: {exc}")
                    raise _Abort from None
                finally:
                    os.close(fd)
                ex.result.files.append(ExtractedFile(name, info.file_size, sha256))


class ReadStream(Protocol):
    """What a streamed extraction reads: ``read(n)``, at most ``n`` bytes, ``b""`` at the end."""

    def read(self, n: int = -1, /) -> bytes: ...


class _CountingReader:
    """File wrapper counting the compressed bytes tarfile has pulled from disk."""

    def __init__(self, f: ReadStream):
        self._f = f
        self.bytes_read = 0

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        self.bytes_read += len(data)
        return data


def _refuse_too_many_members(fd: int, ex: _Extractor) -> None:
    """Abort before extracting a plain tar whose headers count too many entries."""
    count = count_members(fd, ex.limits.max_entries)
    if count is not None and count > ex.limits.max_entries:
        ex.problem("", f"archive has more than {ex.limits.max_entries} entries "
                       f"(limit max_entries={ex.limits.max_entries})")
        raise _Abort


def _tar_target(member: tarfile.TarInfo, ex: _Extractor) -> str | None:
    """The checked name to write ``member`` to; ``None`` for an entry written nowhere (a
    directory, a refused entry, or any entry once a problem was found: headers are
    still read to report every problem)."""
    if normalise_entry_name(member.name) == "" and member.isdir():
        return None  # the "./" root entry
    special = _special_kind_tar(member)
    if special:
        ex.problem(member.name, special)
        return None
    name = ex.check_name(member.name, member.isdir())
    if name is None or member.isdir():
        return None
    if not ex.declare(name, member.size, None) or ex.result.problems:
        return None
    return name


def _copy_streamed_entry(tf: tarfile.TarFile, member: tarfile.TarInfo, name: str, fd: int,
                         ex: _Extractor, counter: _CountingReader) -> str:
    """One entry of a tar read as a stream (compressed, or not seekable), through Python
    and hashed on the way (its SHA-256), the stream's compression ratio checked as it
    grows (about 1 for a plain tar)."""
    src = tf.extractfile(member)
    assert src is not None
    digest = hashlib.sha256()
    written = 0
    while chunk := src.read(CHUNK_BYTES):
        _write_all(fd, chunk, digest)
        written += len(chunk)
        ex.check_stream_ratio(name, member.offset_data + written, counter.bytes_read)
    return digest.hexdigest()


def _open_tar(raw: ReadStream, counter: _CountingReader, ex: _Extractor,
              compressed: bool, seekable: bool) -> tarfile.TarFile:
    """``raw`` as a tar: random access (``r:``) for a plain tar in a file, else a stream
    through ``counter``: compressed (``r|gz``) in tarfile's small blocks, so that a bomb
    is caught within a few of them, or plain (``r|``) in :data:`CHUNK_BYTES` blocks."""
    try:
        if compressed:
            return tarfile.open(fileobj=cast(Any, counter), mode="r|gz")
        if seekable:
            return tarfile.open(fileobj=cast(BinaryIO, raw), mode="r:")
        return tarfile.open(fileobj=cast(Any, counter), mode="r|", bufsize=CHUNK_BYTES)
    except (tarfile.TarError, OSError, EOFError) as exc:
        ex.problem("", f"not a readable {'tar.gz' if compressed else 'tar'} archive: {exc}")
        raise _Abort from None


def _extract_tar(raw: ReadStream, ex: _Extractor, compressed: bool, seekable: bool) -> None:
    """Every entry of the tar ``raw``: a plain tar in a file (``seekable``) is counted
    first and its members copied in the kernel; a compressed or streamed one goes
    through Python, each member hashed as it is written."""
    streamed = compressed or not seekable
    counter = _CountingReader(raw)
    tf = _open_tar(raw, counter, ex, compressed, seekable)
    fd = cast(BinaryIO, raw).fileno() if not streamed else -1  # seekable: a file
    if not streamed:
        _refuse_too_many_members(fd, ex)
    try:
        while (member := tf.next()) is not None:
            if not compressed:
                cast(Any, tf).members.clear()  # the tar keeps every header: don't
            ex.count_entry()
            if streamed:  # the stream so far, headers and skipped data included
                ex.check_stream_ratio(member.name, member.offset, counter.bytes_read)
            name = _tar_target(member, ex)
            if name is None:
                continue
            out = ex.open_target(name)
            sha256 = None
            try:
                if streamed:
                    sha256 = _copy_streamed_entry(tf, member, name, out, ex, counter)
                else:  # the file is exactly this range of the archive
                    _copy_range(fd, out, member.offset_data, member.size)
            finally:
                os.close(out)
            ex.result.files.append(ExtractedFile(name, member.size, sha256))
    except (tarfile.TarError, EOFError, zlib.error) as exc:
        ex.problem("", f"corrupt archive: {exc}")
        raise _Abort from None
    finally:
        tf.close()


def extract_archive(archive: Path, dest: Path, limits: ArchiveLimits | None = None
                    ) -> Extraction:
    """Check an untrusted bundle archive and extract its regular files under ``dest``.

    Parameters
    ----------
    archive
        The uploaded file (zip, tar or tar.gz; the format is read from its first bytes).
    dest
        An existing empty directory on the filesystem where the files will be stored,
        so that they can later be moved into a local object store without a copy.
    limits
        Entry count, total size and compression ratio bounds.

    Returns
    -------
    Extraction
        ``problems`` names every refused entry; when it is not empty ``dest`` holds a
        partial extraction that the caller must delete.
    """
    limits = limits or ArchiveLimits()
    fmt = detect_format(archive)
    result = Extraction(format=fmt)
    if fmt is None:
        result.problems.append(Problem("", "not a zip, tar or tar.gz archive (unrecognised "
                                           "leading bytes)"))
        return result
    ex = _Extractor(dest, limits, compressed_bytes=archive.stat().st_size)
    ex.result = result
    try:
        if fmt == "zip":
            _extract_zip(archive, ex)
        else:
            with open(archive, "rb") as raw:
                _extract_tar(raw, ex, compressed=(fmt == "tar.gz"), seekable=True)
    except _Abort:
        pass
    return result


def extract_tar_stream(stream: ReadStream, fmt: Literal["tar", "tar.gz"], dest: Path,
                       compressed_bytes: int, limits: ArchiveLimits | None = None
                       ) -> Extraction:
    """:func:`extract_archive` for a tar or tar.gz read once, front to back, from
    ``stream`` (only its ``read`` is used): no archive file on disk.

    The same checks, entry by entry (a plain tar's entry count is checked as it goes,
    not before the first entry is written), and every member's SHA-256 comes out of the
    extraction (:attr:`ExtractedFile.sha256`). ``compressed_bytes``: the archive's size,
    for the compression ratio. ``stream`` may hold more after the end of the archive;
    it is not read to its end.
    """
    limits = limits or ArchiveLimits()
    result = Extraction(format=fmt)
    ex = _Extractor(dest, limits, compressed_bytes=compressed_bytes)
    ex.result = result
    with contextlib.suppress(_Abort):
        _extract_tar(stream, ex, compressed=(fmt == "tar.gz"), seekable=False)
    return result
