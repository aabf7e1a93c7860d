"""Phantoms rendered once per test session, cached by their parameters.

Rendering a phantom costs seconds to tens of seconds; many modules need one, and a
module fixture rendered its own. :class:`PhantomCache` (the session fixture
``phantoms`` in ``tests/conftest.py``) renders each distinct
:class:`~app.analysis.phantom.SimulationParams` once and hands every caller the same
:class:`~app.analysis.phantom.SimulationResult`: its bundle is shared, so a test that
changes a bundle copies it first (``shutil.copytree``).

``TREMOR_PHANTOM_CACHE=DIR`` keeps the phantoms across runs in ``DIR`` (the fast loop
of a developer), keyed by the parameters and by the source of the code that writes a
phantom (``app/analysis/phantom/`` and ``app/analysis/io/``): a change there renders
anew. Without it, a run on several processes (pytest-xdist) shares one cache in the
run's temporary directory, so a phantom two processes need is rendered once; a serial
run keeps it in its session's temporary directory. Where processes share a cache, each
key is rendered under an exclusive lock on ``KEY.lock`` and its result written as
``KEY/result.pickle`` before the lock is released: a process that waited loads it.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import pickle
import shutil
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from app.analysis.phantom import SimulationParams, SimulationResult

REPO_DIR = Path(__file__).resolve().parents[1]
#: The code a phantom's files depend on: a change in it invalidates a kept phantom.
WRITER_SOURCES = ("app/analysis/phantom", "app/analysis/io")


def writer_digest() -> str:
    """SHA-256 of the phantom writer's source files (path and content), hex."""
    h = hashlib.sha256()
    for rel in WRITER_SOURCES:
        for path in sorted((REPO_DIR / rel).rglob("*.py")):
            h.update(path.relative_to(REPO_DIR).as_posix().encode())
            h.update(path.read_bytes())
    return h.hexdigest()


class PhantomCache:
    """Phantoms by their parameters, under ``root`` (see the module docstring).

    ``persistent``: kept across runs (keys carry the writer's digest); ``shared``: other
    processes of this run use the same ``root`` (renders under a lock, results pickled).
    """

    def __init__(self, root: Path, *, persistent: bool = False, shared: bool = False) -> None:
        self.root = root
        self.persistent = persistent
        self.shared = shared or persistent
        self._digest = writer_digest() if persistent else ""
        self._results: dict[str, SimulationResult] = {}
        self._lock = threading.Lock()
        self.rendered = 0

    def key(self, params: SimulationParams) -> str:
        """The cache key of ``params`` (and, when kept across runs, of the writer)."""
        text = params.model_dump_json() + self._digest
        return hashlib.sha256(text.encode()).hexdigest()[:20]

    def get(self, params: SimulationParams) -> SimulationResult:
        """The phantom of ``params``, rendered on first use (by any process sharing it)."""
        key = self.key(params)
        with self._lock:
            if key not in self._results:
                with self._across_processes(key):
                    self._results[key] = self._load_or_render(key, params)
            return self._results[key]

    @contextlib.contextmanager
    def _across_processes(self, key: str) -> Iterator[None]:
        """Hold ``KEY.lock`` exclusively when other processes share ``root``."""
        if not self.shared:
            yield
            return
        with open(self.root / f"{key}.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file is closed
            yield

    def _load_or_render(self, key: str, params: SimulationParams) -> SimulationResult:
        from app.analysis.phantom import simulate_bundle

        out = self.root / key
        kept = out / "result.pickle"
        if self.shared and kept.is_file():
            result: SimulationResult = pickle.loads(kept.read_bytes())
            return result
        if out.exists():  # a run stopped while rendering it
            shutil.rmtree(out)
        result = simulate_bundle(out, params)
        self.rendered += 1
        if self.shared:
            partial = kept.with_suffix(".partial")
            partial.write_bytes(pickle.dumps(result))
            os.replace(partial, kept)
        return result


def cache_from_environment(session_tmp: Path, run_tmp: Path | None = None) -> PhantomCache:
    """The cache ``TREMOR_PHANTOM_CACHE`` names (kept across runs); else, where ``run_tmp``
    (the run's temporary directory, above each xdist process's own) is given, one shared
    by the run's processes; else one in ``session_tmp``."""
    kept = os.environ.get("TREMOR_PHANTOM_CACHE")
    if kept:
        root = Path(kept).expanduser().resolve()
        root.mkdir(parents=True, exist_ok=True)
        return PhantomCache(root, persistent=True)
    if run_tmp is not None:
        root = run_tmp / "phantoms-shared"
        root.mkdir(exist_ok=True)
        return PhantomCache(root, shared=True)
    return PhantomCache(session_tmp)
