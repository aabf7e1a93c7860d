"""This host's scratch: ``TREMOR_DATA_DIR/tmp``, private to the process that made each entry.

An upload's archive being checked, its extracted files, a worker's bundle: each lives
here only for the request or analysis that made it and is removed when it ends. Nothing
here is shared with another host or needed after a restart.

Each process makes its entries in a folder of its own, ``tmp/proc-<id>/``, and holds an
exclusive ``flock`` on that folder's ``.owner`` file for as long as it lives; the kernel
drops the lock when the process ends, however it ends (``kill -9`` included). So a
folder whose lock can be taken belongs to no running process: :meth:`Scratch.leftovers`
lists those (and entries outside any process folder older than a day), ``tremor
check`` reports them and every start removes them (:meth:`Scratch.sweep_leftovers`),
while the folders of processes still running on the host are left alone. The folders
are ``0700`` and the files ``0600`` (made through :func:`tempfile.mkdtemp` / ``mkstemp``
or with those modes).
"""
from __future__ import annotations

import atexit
import contextlib
import fcntl
import logging
import os
import shutil
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path, PurePath

log = logging.getLogger(__name__)

#: Entries outside a process folder older than this are a crash's leftovers (no request
#: lasts a day; such entries come from a process of an older layout).
LEFTOVER_AGE_S = 24 * 3600.0
#: A worker's scratch without ``TREMOR_PIPELINE_WORK_DIR``: in the system's temporary
#: folder (the analysis' bundle is on the worker's own disk, never the data folder's).
def worker_scratch(work_dir: Path | None) -> Scratch:
    return Scratch.at(work_dir if work_dir is not None
                      else Path(tempfile.gettempdir()) / "tremor-work")


#: The name of a process's own folder: this prefix and an id.
PROCESS_PREFIX = "proc-"
OWNER_FILE = ".owner"


def is_process_lock(path: PurePath) -> bool:
    """Whether ``path`` is a process's lock in its own folder (``proc-*/.owner``): there
    while that process lives, so not a leftover."""
    return path.name == OWNER_FILE and path.parent.name.startswith(PROCESS_PREFIX)


#: This process's folder under each scratch root, with the descriptor holding its lock
#: (kept open for the life of the process; a forked child makes its own).
_owned: dict[Path, tuple[int, Path, int]] = {}
_owned_lock = threading.Lock()


def _try_lock(path: Path) -> int | None:
    """An open descriptor on ``path`` holding its exclusive lock, or ``None`` if another
    process holds it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    except BaseException:
        os.close(fd)
        raise
    return fd


def _process_dir(root: Path) -> Path:
    """This process's own folder under ``root``, made and locked on first use."""
    with _owned_lock:
        owned = _owned.get(root)
        if owned is not None and owned[0] == os.getpid():
            return owned[1]
        folder = Path(tempfile.mkdtemp(prefix=PROCESS_PREFIX, dir=root))
        fd = _try_lock(folder / OWNER_FILE)
        assert fd is not None, "a new folder's lock is free"
        _owned[root] = (os.getpid(), folder, fd)
        atexit.register(_remove_own, folder, os.getpid())
        return folder


def _remove_own(folder: Path, pid: int) -> None:
    """At a normal exit: this process's folder goes (its requests have ended)."""
    if os.getpid() == pid:
        shutil.rmtree(folder, ignore_errors=True)


@dataclass(frozen=True)
class Leftover:
    """A scratch entry no running process owns: its path, size and how many files or
    folders it holds (0: a process folder its owner left empty)."""

    path: Path
    size_bytes: int
    n_entries: int = 1


def _size_bytes(path: Path) -> int:
    if not path.is_dir() or path.is_symlink():
        return path.lstat().st_size
    total = 0
    for parent, _, files in os.walk(path):
        for name in files:
            with contextlib.suppress(OSError):
                total += (Path(parent) / name).lstat().st_size
    return total


class Scratch:
    """Scratch space under one folder (``data_dir/tmp``)."""

    def __init__(self, data_dir: Path | str, *, root: Path | None = None):
        self.root = root if root is not None else Path(data_dir) / "tmp"
        self.root.mkdir(parents=True, exist_ok=True, mode=0o700)

    @classmethod
    def at(cls, root: Path | str) -> Scratch:
        """Scratch space in ``root`` itself (a worker's ``TREMOR_PIPELINE_WORK_DIR``)."""
        return cls(root, root=Path(root))

    @property
    def own(self) -> Path:
        """This process's folder (made and locked on first use)."""
        return _process_dir(self.root)

    def new_dir(self, prefix: str) -> Path:
        return Path(tempfile.mkdtemp(prefix=prefix, dir=self.own))

    def new_file_path(self, suffix: str = ".part") -> Path:
        """A fresh path (not created) for a file this request writes."""
        return self.own / f"{uuid.uuid4().hex}{suffix}"

    def entries(self) -> list[Path]:
        """Every entry of this process's folder (what its running requests hold)."""
        return sorted(p for p in self.own.iterdir() if p.name != OWNER_FILE)

    @staticmethod
    def remove(path: Path) -> None:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)

    def _orphaned(self, folder: Path) -> bool:
        """Whether no running process holds ``folder``'s lock (taken and let go here)."""
        owner = folder / OWNER_FILE
        if not owner.exists():  # being made this instant, or a broken folder: by age
            return folder.lstat().st_mtime < time.time() - LEFTOVER_AGE_S
        fd = _try_lock(owner)
        if fd is None:
            return False
        os.close(fd)
        return True

    def leftovers(self, older_than_s: float = LEFTOVER_AGE_S) -> list[Leftover]:
        """Entries no running process owns: the folders of processes that ended, and
        entries outside any process folder older than ``older_than_s``."""
        cutoff = time.time() - older_than_s
        own = _owned.get(self.root)
        found = []
        for entry in sorted(self.root.iterdir()):
            try:
                if own is not None and own[0] == os.getpid() and entry == own[1]:
                    continue
                if entry.name.startswith(PROCESS_PREFIX) and entry.is_dir():
                    orphaned = self._orphaned(entry)
                else:
                    orphaned = entry.lstat().st_mtime < cutoff
                if orphaned:
                    held = (sum(1 for p in entry.iterdir() if p.name != OWNER_FILE)
                            if entry.is_dir() and entry.name.startswith(PROCESS_PREFIX) else 1)
                    found.append(Leftover(entry, _size_bytes(entry), held))
            except OSError:
                continue
        return found

    def sweep_leftovers(self, older_than_s: float = LEFTOVER_AGE_S) -> int:
        """Remove :meth:`leftovers` (what a killed process left behind); how many."""
        found = self.leftovers(older_than_s)
        for leftover in found:
            self.remove(leftover.path)
        if found:
            log.info("removed %d leftover scratch entries (%d bytes) from %s", len(found),
                     sum(f.size_bytes for f in found), self.root)
        return len(found)
