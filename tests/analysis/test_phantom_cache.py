"""The session's phantom cache (:mod:`tests.phantoms`): one render per parameters, and,
kept across runs, a render again when the writer's code changes."""
from __future__ import annotations

from pathlib import Path

import pytest

from app.analysis.phantom import SimulationParams
from tests.phantoms import PhantomCache

TINY = SimulationParams(width=160, height=90, seconds=2.0, shake_s=1.0, accelerometer=False,
                        seed=21)


def test_one_render_per_parameters(tmp_path: Path) -> None:
    cache = PhantomCache(tmp_path)
    first = cache.get(TINY)
    assert cache.get(SimulationParams(**TINY.model_dump())) is first and cache.rendered == 1
    other = cache.get(TINY.model_copy(update={"seed": 22}))
    assert other.bundle_dir != first.bundle_dir and cache.rendered == 2
    assert (first.bundle_dir / "manifest.json").is_file()


def test_kept_across_runs_until_the_writer_changes(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    first = PhantomCache(tmp_path, persistent=True)
    made = first.get(TINY)
    again = PhantomCache(tmp_path, persistent=True)
    kept = again.get(TINY)
    assert again.rendered == 0 and kept.bundle_dir == made.bundle_dir
    assert kept.truth == made.truth
    # another writer (its source digest) is another key: rendered anew
    monkeypatch.setattr("tests.phantoms.writer_digest", lambda: "another writer")
    changed = PhantomCache(tmp_path, persistent=True)
    assert changed.key(TINY) != again.key(TINY)
    assert changed.get(TINY).bundle_dir != made.bundle_dir and changed.rendered == 1


def test_processes_sharing_a_cache_render_each_phantom_once(tmp_path: Path) -> None:
    """Two caches on one folder (as two xdist processes of a run hold them) asked for the
    same phantom at once: one renders under the key's lock, the other waits and loads it."""
    import threading

    caches = [PhantomCache(tmp_path, shared=True) for _ in range(2)]
    results: list = [None, None]
    start = threading.Barrier(2)

    def ask(i: int) -> None:
        start.wait()
        results[i] = caches[i].get(TINY)

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sum(c.rendered for c in caches) == 1
    assert results[0].bundle_dir == results[1].bundle_dir
    assert results[0].truth == results[1].truth
    assert (results[0].bundle_dir / "manifest.json").is_file()
